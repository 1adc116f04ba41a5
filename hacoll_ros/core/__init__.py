"""Pure numpy/scipy/pinocchio/OMPL core of hacoll_ros (no rclpy imports)."""
