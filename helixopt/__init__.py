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
    "in_plane_axis": "helixopt.coils",
    "CoilAllocation": "helixopt.convex.allocation",
    "FieldReach": "helixopt.convex.allocation",
    "AllocationCard": "helixopt.convex.allocation",
    "max_field_along": "helixopt.convex.allocation",
    "isotropic_reach": "helixopt.convex.allocation",
    "rotating_reach": "helixopt.convex.allocation",
    "reach_table": "helixopt.convex.allocation",
    "allocate": "helixopt.realtime",
    "Allocator": "helixopt.realtime",
    "AllocationResult": "helixopt.realtime",
    # robots, plant, acquisition
    "Robot": "helixopt.robot",
    "TS": "helixopt.robot",
    "HS": "helixopt.robot",
    "Plant": "helixopt.plant",
    "PlantState": "helixopt.plant",
    "PlantTrace": "helixopt.plant",
    "Disturbances": "helixopt.plant",
    "acquire": "helixopt.acquisition",
    "Dataset": "helixopt.acquisition",
    "drive": "helixopt.acquisition",
    # SVR
    "WeightedSVRPrimal": "helixopt.convex.svr",
    "WeightedSVRDual": "helixopt.convex.svr",
    "WeightedSVR": "helixopt.estimators",
    "DirectionInverseMap": "helixopt.estimators",
    "transfer_weights": "helixopt.estimators",
    "TransferSet": "helixopt.estimators",
    "Kernel": "helixopt.convex.svr",
    "kernel_factor": "helixopt.convex.svr",
    "feature_map": "helixopt.convex.svr",
    "lowrank_ipm": "helixopt.convex.svr",
    # VRFT
    "VRFTProblem": "helixopt.convex.vrft",
    "ExtendedPID": "helixopt.tuning",
    "LinearBasis": "helixopt.tuning",
    "Stability": "helixopt.tuning",
    "VRFTBounds": "helixopt.tuning",
    "AutoPrefilter": "helixopt.tuning",
    "ARXInstrument": "helixopt.tuning",
    "VRFTResult": "helixopt.tuning",
    "VRFTCertificate": "helixopt.tuning",
    "virtual_reference": "helixopt.tuning",
    "delta_response": "helixopt.tuning",
    "vrft": "helixopt.tuning",
    # vision
    "MicroscopeRenderer": "helixopt.vision",
    "RobotTracker": "helixopt.vision",
    "Measurement": "helixopt.vision",
    "VisionError": "helixopt.vision",
    "SyntheticVideo": "helixopt.vision",
    "synthetic_video": "helixopt.vision",
    "write_video": "helixopt.vision",
    "read_track": "helixopt.vision",
    "track_video": "helixopt.vision",
    # guidance, control, loop, experiments
    "Path": "helixopt.guidance",
    "plan_path": "helixopt.guidance",
    "PathSmoother": "helixopt.guidance",
    "PathFollower": "helixopt.guidance",
    "errors": "helixopt.guidance",
    "guiding_direction": "helixopt.guidance",
    "clearance": "helixopt.guidance",
    "wrap_angle": "helixopt.guidance",
    "HeadingController": "helixopt.controllers",
    "LinearController": "helixopt.controllers",
    "step_metrics": "helixopt.loop",
    "StepMetrics": "helixopt.loop",
    "motion_headings": "helixopt.loop",
    "OpenLoop": "helixopt.controllers",
    "PID": "helixopt.controllers",
    "SVRFeedforward": "helixopt.controllers",
    "D2OIC": "helixopt.controllers",
    "LoopConfig": "helixopt.loop",
    "TrajectoryRecord": "helixopt.loop",
    "simulate": "helixopt.loop",
    "step_test": "helixopt.loop",
    "track_path": "helixopt.loop",
    "StudyConfig": "helixopt.experiments",
    "design": "helixopt.experiments",
    "run_study": "helixopt.experiments",
    "demo": "helixopt.experiments",
    "sweep": "helixopt.experiments",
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
