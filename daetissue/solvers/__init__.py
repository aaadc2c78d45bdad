"""Layer 4, solvers: one protocol driver and the integrators it drives (SUNDIALS IDA,
the thesis's theta-scheme), and the reduced ODE used for SciPy comparisons."""
