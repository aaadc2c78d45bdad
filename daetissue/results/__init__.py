"""Layer 5, results: the plain :class:`Result`, the recorder that collects a run, the
run directory (written and read in one module) and VTK export."""
