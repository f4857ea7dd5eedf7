"""The plugin API: what a robot or attribute plugin declares (its base classes, hook specs, the simulation it sees)."""
