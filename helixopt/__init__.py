"""helixopt: design, inspect and validate D²-OIC controllers for magnetic helical microrobots.

The public API is re-exported here and imported lazily, so ``import helixopt`` stays fast and
does not pull in OpenCV or matplotlib until they are used.

Modules
-------
coils          eight-coil geometry, field and gradient matrices, rotating fields (eqs. 1-4)
convex         the explicit cvxpy problems: coil allocation, weighted ε-SVR, VRFT
realtime       the real-time coil allocation path, equal to the cvxpy problem's currents
robot, plant   helical robots (TS, HS) and the simulated physical system
estimators     a scikit-learn compatible weighted SVR and the TS→HS transfer weights
tuning         VRFT front end: data -> controller + stability certificate
vision         microscope frames and the OpenCV tracker
guidance       paths, yaw/distance errors, guiding direction, obstacle-avoiding planner
controllers    open loop, PID, SVR-only, D²-OIC
loop           multi-rate closed-loop simulation
experiments    the paper's protocols and metrics
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

# public name -> module that defines it
_EXPORTS: dict[str, str] = {
    # foundation
    "ConvexProblem": "helixopt.convex.base",
    "SolveReport": "helixopt.convex.base",
    "load_card": "helixopt.cards",
    "open_card": "helixopt.cards",
    # coils and allocation
    "EightCoilSystem": "helixopt.coils",
    "rotating_field": "helixopt.coils",
    "rodrigues": "helixopt.coils",
    "CoilAllocation": "helixopt.convex.allocation",
    "allocate": "helixopt.realtime",
    # robots and plant
    "Robot": "helixopt.robot",
    "Plant": "helixopt.plant",
    # SVR
    "WeightedSVRPrimal": "helixopt.convex.svr",
    "WeightedSVRDual": "helixopt.convex.svr",
    "WeightedSVR": "helixopt.estimators",
    "DirectionInverseMap": "helixopt.estimators",
    "transfer_weights": "helixopt.estimators",
    # VRFT
    "VRFTProblem": "helixopt.convex.vrft",
    "ExtendedPID": "helixopt.tuning",
    "vrft": "helixopt.tuning",
    # vision
    "MicroscopeRenderer": "helixopt.vision",
    "RobotTracker": "helixopt.vision",
    "track_video": "helixopt.vision",
    # guidance, control, loop
    "Path": "helixopt.guidance",
}

__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'helixopt' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
