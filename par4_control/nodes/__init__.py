"""par4_control/nodes."""
