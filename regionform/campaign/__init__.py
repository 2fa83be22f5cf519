"""Simulation campaigns: parameter sweeps of a scenario, their runs and their figures, on dask.
"""
