"""What runs at the control rate: guidance (eqs. 10-17), the heading controllers, metrics.

``control`` may import ``core``, ``hardware``, ``solvers``, ``convex`` and ``datadriven``.
"""
