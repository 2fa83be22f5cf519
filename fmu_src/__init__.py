"""Sources of the FMU: the pythonfmu slave template (and the native FMI wrapper in ``native/``)."""
