"""Adapters of the batched env to other libraries' interfaces: Gymnasium and Stable-Baselines3."""
