"""The algorithm: numpy, scipy and numba only; never rclpy or ROS messages."""
