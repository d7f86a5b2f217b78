"""ROS 2 nodes: thin rclpy layers over the numpy core (parameters, QoS, messages, diagnostics)."""
