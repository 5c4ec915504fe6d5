"""ROS-free design library for distributed output consensus (never imports rclpy)."""
