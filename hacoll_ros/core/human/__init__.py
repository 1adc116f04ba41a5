"""
The person: skeletons, the body model and the occupancy count H (eq. 1).

Owns ``skeleton`` (joint profiles, checks, ingestion, joint speed tracks), ``body_model``
(24 cylindrical links, sample points) and ``occupancy`` (H, the joints' grid coverage).
Imports only the core foundation (``errors``, ``config``, ``grid``, ``pose_math``).
"""
