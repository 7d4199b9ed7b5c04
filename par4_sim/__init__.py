"""par4 simulator core: closed-chain dynamics (Pinocchio), drives, faults (no rclpy)."""
