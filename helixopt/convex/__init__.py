"""The explicit cvxpy problems of helixopt and their shared base.

- :mod:`helixopt.convex.base`        ConvexProblem and SolveReport
- :mod:`helixopt.convex.allocation`  current-minimising coil allocation
- :mod:`helixopt.convex.svr`         weighted ε-SVR, primal and dual
- :mod:`helixopt.convex.vrft`        VRFT least squares with stability constraints

Only problems live here: each builds its ``cp.Problem`` once and solves it with a named solver.
``convex`` may import ``core``, ``hardware`` and ``solvers``.
"""

from helixopt.convex.base import COMPARISON_TOL, ConvexProblem, SolveReport

__all__ = ["COMPARISON_TOL", "ConvexProblem", "SolveReport"]
