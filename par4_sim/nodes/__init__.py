"""par4_sim/nodes."""
