"""The FMI layer: the variable table generated from the registries, the scenario <-> parameter codec,
the modelDescription, the FMU builds (Python and native runtimes), FMU states and the driver.
"""
