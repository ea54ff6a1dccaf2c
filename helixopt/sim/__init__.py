"""The simulated world: the bench (plant, disturbances), the microscope renderer, the closed loop.

``sim`` stands in for a lab's rig. It may import every folder below ``studies``; nothing below
it imports ``sim``.
"""
