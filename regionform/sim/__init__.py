"""Running simulations: the master (in-process engine or FMU), results and result folders,
systems of connected FMUs, SSP archives and the leader vehicle's FMU.
"""
