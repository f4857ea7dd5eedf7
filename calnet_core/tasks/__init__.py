"""Tasks and environments: task specs, the plugin registry, composition into one MuJoCo model, the batched env."""
