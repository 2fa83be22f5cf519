"""Simulation campaigns (parameter sweeps) on dask.distributed - being written."""


def add_parser(sub) -> None:
    """Register the ``campaign`` subcommand (filled in with the campaign feature)."""
