"""Layer 1, the model: each law written once in CasADi (``laws``), the per-bar
functions derived from it (``kernels``), and their fast evaluation (``codegen``)."""
