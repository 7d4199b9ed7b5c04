"""par4_can: the drive bridge's CAN backend, the cell's frame codec (config/par4_cell.dbc) and the emulated cell."""
