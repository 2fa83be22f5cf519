"""The engine: the swarm's state and guard, the communication step, and the steppers that advance
it (numpy RK4 and the compiled paths; the numba kernels are standalone files the FMU loads by path).
"""
