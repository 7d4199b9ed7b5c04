"""par4's wiring (topics, services, QoS, array layouts, joint names) and message helpers."""
