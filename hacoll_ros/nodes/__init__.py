"""rclpy nodes of hacoll_ros, one Node subclass per module."""
