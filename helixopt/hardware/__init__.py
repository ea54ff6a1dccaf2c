"""The physical things a lab owns: coil systems (field models, calibrations) and helical robots.

``hardware`` may import ``core`` only.
"""
