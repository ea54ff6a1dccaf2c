"""The paper's experiments as studies: configuration, protocols, study, demo and sweep.

``studies`` may import every folder except ``studio``.
"""
