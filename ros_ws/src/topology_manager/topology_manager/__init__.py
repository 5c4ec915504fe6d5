"""rclpy node publishing the active communication graph (Markov maths: consensus_core.network.markov)."""
