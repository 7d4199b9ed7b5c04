"""par4_tools."""
