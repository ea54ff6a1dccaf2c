"""Finding the robot in microscope frames (OpenCV) and reading and writing videos and tracks.

It runs on real videos, so it is not part of ``sim``. ``vision`` may import ``core`` only.
"""
