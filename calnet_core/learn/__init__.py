"""Learning: PPO, the rollout collector, the training loop, the curriculum, checkpoints and worker processes."""
