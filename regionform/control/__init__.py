"""The controller of eqs. (8)-(20) and V of eq. (22), the neighbour sets N_i (eq. 12), and the swarm
structures (one group, several groups) that compose them into one closed-loop right-hand side.
"""
