"""The sweeps shipped with regionform (package data: ``regionform._sweeps``)."""
