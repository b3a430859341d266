"""Unit-free numerical kernels (SI units, float64), numba-jitted where hot.

Nothing in this sub-package imports the CLI, plotting or I/O code, and nothing here
validates user input: the public modules one level up do that and then call these
kernels with clean, contiguous float64 arrays.
"""
