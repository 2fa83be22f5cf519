"""Robot models: the model interface (dim, dof, parameters, kinematic), the point mass and the
vessel of eqs. (1), (2), (18) with their regressors, the unicycle, and the registry.
"""
