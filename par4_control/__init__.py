"""par4 control core: kinematics, trajectories, controllers and metrics (numpy only, no rclpy)."""
