"""The physical things a lab owns: coil systems (field models, calibrations) and helical robots.

``hardware`` may import ``core`` only, and numpy/scipy (PyYAML only to read YAML files).
Importing it registers every coil-system implementation and the calibration readers, so
``CoilSystem.from_file``, ``CoilSystem.fit`` and ``CoilSystem.from_dict`` work on any of them.
"""

from helixopt.hardware import (  # noqa: F401
    calibration,
    coils,
    fitting,
    matrix,
    mpem,
    polynomial,
    system,
)
