"""The physical things a lab owns: coil systems (field models, calibrations) and helical robots.

``hardware`` may import ``core`` only, and numpy/scipy (PyYAML only to read YAML files).
``CoilSystem.from_file``, ``CoilSystem.fit`` and ``CoilSystem.from_dict`` import the module of
the format or model they need on first use, so loading one system (as the rig runtime does)
does not import the readers and models of all the others.
"""
