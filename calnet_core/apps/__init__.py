"""Applications on top of the library: the demo, sweeps, the composition matrix, plots."""
