"""Regions: the objective functions f_l of eq. (3) with their gradients and Hessians, planar and
3-D shapes, exact distances and outlines, and the registry of shape kinds.
"""
