"""The D²-OIC design from data: datasets, the SVR inverse model, TS→HS transfer, VRFT.

Everything here learns from logged data only. ``datadriven`` may import ``core``, ``hardware``,
``solvers`` and ``convex``.
"""
