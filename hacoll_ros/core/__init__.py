"""
Pure numpy/scipy/pinocchio/OMPL core of hacoll_ros (no rclpy imports).

Subpackages in the order data flows; each imports only the foundation modules here and the
subpackages before it (``test/packaging/test_import_layers.py``):

``human`` -> ``maps`` -> ``robot`` -> ``planning`` -> ``execution``

The foundation every subpackage may import: ``errors`` (the exception types), ``config``
(YAML loading, shared option checks, the config directory), ``cancellation`` (Event or
callable), ``grid`` (the voxel grid every map and the occupancy count share) and ``pose_math``
(rpy / quaternion / 4x4 transforms).
"""
