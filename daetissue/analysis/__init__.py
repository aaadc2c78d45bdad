"""Layer 6, analysis: moduli from signals, the linear probe, nodal stress and cells."""
