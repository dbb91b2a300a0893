"""Thin rclpy nodes: message -> arrays -> one core call -> message."""
