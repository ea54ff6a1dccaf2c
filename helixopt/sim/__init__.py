"""The simulated world: the bench (plant, disturbances), the microscope renderer, the closed loop.

``sim`` stands in for a lab's rig: :mod:`~helixopt.sim.plant` (the robot in the coils, with its
numba integrators in :mod:`~helixopt.sim.kernels` and its configuration in
:mod:`~helixopt.sim.disturbances`), :mod:`~helixopt.sim.microscope` (the camera's frames) and
the closed loop. It may import every folder below ``studies``; nothing below it imports ``sim``.
"""
