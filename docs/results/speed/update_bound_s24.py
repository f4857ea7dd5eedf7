"""One-off: the lean update against its own matrix products. One update of ball2d reaching's sizes
at train_speed.py's settings (64 envs x 64 steps, minibatch 1024, 10 epochs, 64-64 tanh policy and
value, 12 inputs, one torch thread), timed whole, and the same update's matrix products alone (the
forward, input-gradient and weight-gradient product of every layer, the same shapes and count);
the fastest of six interleaved rounds of each. Prints both per environment step.

python docs/results/speed/update_bound_s24.py
"""

import time

import torch

from calnet_core.learn.lean import LeanUpdater
from calnet_core.learn.ppo import PPOConfig, Rollout
from calnet_core.policy.nets import GaussianPolicy, NetConfig, ValueNet

OBS, ACT, T, N, M, EPOCHS = 12, 2, 64, 64, 1024, 10


def main() -> None:
    torch.set_num_threads(1)
    torch.manual_seed(0)
    net = NetConfig()
    policy, value = GaussianPolicy(OBS, ACT, net), ValueNet(OBS, net)
    updater = LeanUpdater(policy, value, 3e-4)
    rollout = Rollout.empty(T, N, OBS, OBS, ACT)
    for field in (rollout.policy_in, rollout.value_in, rollout.actions, rollout.log_probs, rollout.values, rollout.rewards):
        field.normal_()
    rollout.dones.zero_()
    advantages, returns = torch.randn(T, N), torch.randn(T, N)
    config = PPOConfig(num_envs=N, rollout_steps=T, minibatch_size=M, epochs=EPOCHS)
    shapes = [(lin.in_features, lin.out_features) for seq in (policy.mean, value.net) for lin in seq if isinstance(lin, torch.nn.Linear)]
    mats = [
        (torch.randn(M, i), torch.randn(o, i), torch.randn(M, o), torch.empty(M, o), torch.empty(M, i), torch.empty(o, i))
        for i, o in shapes
    ]
    minibatches = EPOCHS * (T * N // M)

    def products() -> None:
        for _ in range(minibatches):
            for x, w, d, y, dx, dw in mats:
                torch.mm(x, w.t(), out=y)
                torch.mm(d, w, out=dx)
                torch.mm(d.t(), x, out=dw)

    def whole() -> None:
        updater.update(rollout, advantages, returns, config, torch.Generator().manual_seed(0))

    best = {"update": float("inf"), "products": float("inf")}
    for _ in range(6):
        for name, fn in (("update", whole), ("products", products)):
            start = time.perf_counter()
            fn()
            best[name] = min(best[name], time.perf_counter() - start)
    steps = T * N
    flops = sum(3 * 2 * M * i * o for i, o in shapes) * minibatches
    print(
        f"the lean update {best['update'] * 1e3:.1f} ms, {best['update'] / steps * 1e6:.1f} us per environment step; "
        f"its matrix products alone {best['products'] * 1e3:.1f} ms, {best['products'] / steps * 1e6:.1f} us per "
        f"step ({flops / best['products'] / 1e9:.1f} GFLOP/s)"
    )


if __name__ == "__main__":
    main()
