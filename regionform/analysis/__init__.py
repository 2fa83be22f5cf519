"""Looking at results: figures, animations, CSV comparison and the independent cross-check.
"""
