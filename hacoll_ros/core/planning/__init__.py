"""
Motion planning: STOMP over eq. (8), the OMPL RRT baseline, timing and the metrics.

Owns ``planner`` (one request: guesses, STOMP, selection, validation, fallback), ``stomp``,
``rrt_baseline``, ``initial_guesses``, ``timing`` (TOPP-RA within the limits), ``map_timing``
(human-aware timing from the map) and ``metrics`` (eqs. 9, 10). Imports the core foundation,
``human``, ``maps`` and ``robot``.
"""
