"""The controller bundle and the runtime that drives a rig with it (numpy, scipy, daqp, numba).

A bundle (:mod:`helixopt.runtime.bundle`) is the designed controller as files; the
:class:`~helixopt.runtime.runtime.Runtime` turns camera positions into coil currents at the
control rate, on a lab's rig or on the simulated bench. ``runtime`` may import ``core``,
``hardware``, ``solvers``, ``control``, the file formats of ``datadriven.logs`` and the checks
of ``datadriven.data_checks``, and of third-party packages only numpy, scipy, daqp and numba
(the compiled allocator)
(a test checks that loading a bundle imports no cvxpy, scikit-learn, OpenCV or matplotlib).
"""

from helixopt.runtime.runtime import Runtime, RuntimeConfig, StepOutput

__all__ = ["Runtime", "RuntimeConfig", "StepOutput"]
