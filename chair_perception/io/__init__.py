"""ROS messages and recordings <-> numpy arrays."""
