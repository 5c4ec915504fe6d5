"""rclpy nodes (agent, recorder) and the in-process runner for output consensus."""
