"""The scenarios shipped with regionform (package data: ``regionform._scenarios``)."""
