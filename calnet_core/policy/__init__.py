"""Policy networks and module files (safetensors with JSON metadata)."""
