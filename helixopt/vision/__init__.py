"""Finding the robot in microscope frames (OpenCV) and reading and writing videos and tracks.

It runs on real videos, so it is not part of ``sim`` (the simulated microscope is
:mod:`helixopt.sim.microscope`). ``vision`` may import ``core`` only.
"""
