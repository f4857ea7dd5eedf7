import sys, time, torch
from calnet_core.config import TrainConfig, default_base_task, defaults_for
from calnet_core.train import train_base
torch.set_num_threads(1)
overlap = sys.argv[1]
envs = int(sys.argv[2]); rollout = max(8, 4096 // envs)
cfg = TrainConfig.load(None, ["total_steps=327680", "curriculum.enabled=false", "checkpoint_every=0",
                              f"ppo.num_envs={envs}", f"ppo.rollout_steps={rollout}", "ppo.minibatch_size=1024",
                              "ppo.epochs=10", f"ppo.overlap={overlap}"], defaults_for("base"))
t = time.perf_counter()
train_base(cfg.model_copy(update={"task": default_base_task("ball2d")}), progress=False)
print("wall", time.perf_counter() - t)
