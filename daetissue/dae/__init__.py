"""Layer 3, the DAE F(t, y, ydot) = 0 of a scene: the unknowns' layout, the drive, the
assembled CasADi graph, consistent states, one static condensation, diagnosis."""
