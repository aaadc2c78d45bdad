"""Layer 8, applications: compare, bench, fitting, frequency sweeps, plots, the CLI."""
