"""Scenario files: the TOML schema and its checks, robot starts, groups and the leader table.
"""
