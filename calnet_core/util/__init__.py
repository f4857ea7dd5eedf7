"""Small helpers every layer may use: typed errors, number checks, atomic file writes."""
