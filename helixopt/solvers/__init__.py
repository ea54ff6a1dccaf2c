"""Hand-written numerical solvers that need neither cvxpy nor scikit-learn.

Kernel matrices and their factors, the structured low-rank interior point for the SVR dual, and
the real-time coil allocators (least norm, DAQP, active set). They solve the same problems as
:mod:`helixopt.convex` states, and are checked against it. ``solvers`` may import ``core`` and
``hardware``; it imports only numpy, scipy, daqp and numba, so the rig runtime can use it.
"""
