"""One-off (session 26), a what-if for a compiled core: the lean update's policy step with its
loss's elementwise part (log-probability, ratio, clipped surrogate, d log pi, d mean and log_std's
gradient: about twenty torch ops over the minibatch) fused into one C++ loop, compiled here with
``torch.utils.cpp_extension`` (needs ninja and a C++ compiler; not a dependency of calnet). The
networks' forward and backward stay torch's. A second variant runs the whole step from C++ (ATen's
addmm, sigmoid and mm, as the lean update uses them, the fused loss, and 1 - h^2 in one loop). It checks both variants' gradients
against the lean step's and times the three on one 1,024-row minibatch (ball2d reaching's sizes,
one torch thread).

    pip install ninja; python docs/results/speed/fused_loss_s26.py
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import torch
from torch.utils.cpp_extension import load_inline

from calnet_core.learn.lean import LeanUpdater, _Stats
from calnet_core.learn.ppo import PPOConfig
from calnet_core.policy.nets import GaussianPolicy, NetConfig, ValueNet

sys.path.insert(0, str(Path(__file__).resolve().parent))
from step_parts_s25 import best_us  # the one-off beside this one: the fastest of five rounds, in us

SOURCE = r"""
#include <torch/extension.h>
#include <cmath>

// mu, a: (m, k) float32; log_std: (k,); old_logp, neg_adv: (m,); out: d_mu (m, k), d_log_std (k,),
// and the statistics' rows log_ratio, ratio, surrogate (m,)
void fused_loss(torch::Tensor mu, torch::Tensor a, torch::Tensor log_std, torch::Tensor old_logp,
                torch::Tensor neg_adv, double eps, torch::Tensor d_mu, torch::Tensor d_log_std,
                torch::Tensor log_ratio, torch::Tensor ratio, torch::Tensor surrogate) {
  const int64_t m = mu.size(0), k = mu.size(1);
  const float* pm = mu.data_ptr<float>(); const float* pa = a.data_ptr<float>();
  const float* ls = log_std.data_ptr<float>(); const float* olp = old_logp.data_ptr<float>();
  const float* na = neg_adv.data_ptr<float>();
  float* dm = d_mu.data_ptr<float>(); float* dls = d_log_std.data_ptr<float>();
  float* lr = log_ratio.data_ptr<float>(); float* r = ratio.data_ptr<float>(); float* s = surrogate.data_ptr<float>();
  float inv_std[16], sum_ls = 0.f;
  for (int64_t j = 0; j < k; ++j) { inv_std[j] = std::exp(-ls[j]); dls[j] = 0.f; sum_ls += ls[j]; }
  const float c = 0.5f * k * std::log(2.0f * static_cast<float>(M_PI));
  const float lo = 1.0f - static_cast<float>(eps), hi = 1.0f + static_cast<float>(eps);
  for (int64_t i = 0; i < m; ++i) {
    float z2sum = 0.f, z[16];
    for (int64_t j = 0; j < k; ++j) { z[j] = (pa[i * k + j] - pm[i * k + j]) * inv_std[j]; z2sum += z[j] * z[j]; }
    const float logp = -0.5f * z2sum - sum_ls - c;
    lr[i] = logp - olp[i];
    r[i] = std::exp(lr[i]);
    const float unclipped = na[i] * r[i], clipped = na[i] * std::min(std::max(r[i], lo), hi);
    s[i] = std::max(unclipped, clipped);
    const float d_logp = unclipped >= clipped ? unclipped / m : 0.f;
    for (int64_t j = 0; j < k; ++j) {
      dm[i * k + j] = d_logp * z[j] * inv_std[j];
      dls[j] += d_logp * (z[j] * z[j] - 1.f);
    }
  }
}

// the whole policy step of a tanh MLP, from C++, with the lean update's kernels: forward (addmm,
// tanh as 2 sigmoid(2 z) - 1), the fused loss above, and backward (weight and bias gradients in
// place, the wider product for a narrow layer, 1 - h^2 in one loop); ATen's ops, none from Python
void whole_step(torch::Tensor x, std::vector<torch::Tensor> weights, std::vector<torch::Tensor> biases,
                std::vector<torch::Tensor> weight_grads, std::vector<torch::Tensor> bias_grads,
                torch::Tensor a, torch::Tensor log_std, torch::Tensor old_logp, torch::Tensor adv, double eps,
                torch::Tensor d_log_std, torch::Tensor log_ratio, torch::Tensor ratio, torch::Tensor surrogate) {
  const size_t n = weights.size();
  std::vector<torch::Tensor> outs{x};
  for (size_t i = 0; i < n; ++i) {
    if (i + 1 < n) {  // tanh z = 2 sigmoid(2 z) - 1, as the lean update computes it (faster than tanh here)
      auto h = at::addmm(biases[i], outs.back(), weights[i].t(), 2.0, 2.0).sigmoid_();
      outs.push_back(h.mul_(2.0).sub_(1.0));
    } else {
      outs.push_back(at::addmm(biases[i], outs.back(), weights[i].t()));
    }
  }
  auto neg_adv = (adv.mean() - adv) / (adv.std() + 1e-8);
  auto d = at::empty_like(outs.back());
  fused_loss(outs.back(), a, log_std, old_logp, neg_adv, eps, d, d_log_std, log_ratio, ratio, surrogate);
  for (size_t i = n; i-- > 0;) {
    if (weights[i].size(1) < weights[i].size(0)) {  // the wider product, as the lean update does
      weight_grads[i].copy_(at::mm(outs[i].t(), d).t());
    } else {
      at::mm_out(weight_grads[i], d.t(), outs[i]);
    }
    at::sum_out(bias_grads[i], d, 0);
    if (i) {
      d = d.mm(weights[i]);
      float* pd = d.data_ptr<float>(); const float* ph = outs[i].data_ptr<float>();
      for (int64_t j = 0, e = d.numel(); j < e; ++j) pd[j] *= 1.f - ph[j] * ph[j];
    }
  }
}
"""


def whole_step(updater: LeanUpdater, kernel, x, a, mb_adv, old_logp, config, stats: _Stats, row: int) -> None:
    """The same policy step, all of it in C++ (``whole_step`` above)."""
    mlp, log_std = updater.mean_mlp, updater.policy.log_std
    kernel.whole_step(
        x,
        mlp.weights,
        mlp.biases,
        [lin.weight.grad for lin in mlp.layers],
        [lin.bias.grad for lin in mlp.layers],
        a,
        log_std.detach(),
        old_logp,
        mb_adv,
        config.clip_range,
        log_std.grad,
        stats.log_ratio[row],
        stats.ratio[row],
        stats.surrogate[row],
    )
    torch.add(log_std, 0.5 * math.log(2 * math.pi * math.e), out=stats.entropy[row])


def fused_step(updater: LeanUpdater, kernel, x, a, mb_adv, old_logp, config, stats: _Stats, row: int, d_mu: torch.Tensor) -> None:
    """``LeanUpdater._policy_step`` without a gate, output_l2 or ent_coef, its loss fused."""
    neg_adv = (mb_adv.mean() - mb_adv) / (mb_adv.std() + 1e-8)
    outs = updater.mean_mlp.forward(x)
    log_std = updater.policy.log_std
    kernel.fused_loss(
        outs[-1],
        a,
        log_std.detach(),
        old_logp,
        neg_adv,
        config.clip_range,
        d_mu,
        log_std.grad,
        stats.log_ratio[row],
        stats.ratio[row],
        stats.surrogate[row],
    )
    updater.mean_mlp.backward(outs, d_mu)
    torch.add(log_std, 0.5 * math.log(2 * math.pi * math.e), out=stats.entropy[row])


def main() -> None:
    torch.set_num_threads(1)
    kernel = load_inline(
        "calnet_fused_loss_s26",
        cpp_sources=SOURCE,
        functions=["fused_loss", "whole_step"],
        extra_cflags=["-O3", "-march=native"],
        verbose=False,
    )
    torch.manual_seed(0)
    obs, act, m = 12, 2, 1024
    policy, value = GaussianPolicy(obs, act, NetConfig()), ValueNet(obs, NetConfig())
    updater = LeanUpdater(policy, value, 3e-4)
    config = PPOConfig(num_envs=64, rollout_steps=64, minibatch_size=m, epochs=10)
    x, a, adv = torch.randn(m, obs), torch.randn(m, act), torch.randn(m)
    with torch.no_grad():
        old_logp = policy.log_prob(x, a)[0] + 0.05 * torch.randn(m)  # ratios near 1, some clipped
        stats = _Stats(4, m, act, False, True, False)
        d_mu = torch.empty(m, act)
        updater._grad.zero_()
        updater._policy_step(x, a, adv, old_logp, config, 0.0, 0.0, stats, 0)
        lean_grad = updater.flat.grad.clone()
        updater._grad.zero_()
        fused_step(updater, kernel, x, a, adv, old_logp, config, stats, 1, d_mu)
        fused_grad = updater.flat.grad.clone()
        updater._grad.zero_()
        whole_step(updater, kernel, x, a, adv, old_logp, config, stats, 2)
        whole_grad = updater.flat.grad.clone()
        scale = lean_grad.abs().max().item()
        for name, grad, r in (("loss fused", fused_grad, 1), ("all in C++", whole_grad, 2)):
            print(
                f"{name}: gradient within {(lean_grad - grad).abs().max().item() / scale:.1e} of the lean one's "
                f"largest entry; surrogate within {(stats.surrogate[0] - stats.surrogate[r]).abs().max().item():.1e}"
            )
        rounds = []
        for _ in range(3):
            lean = best_us(lambda: updater._policy_step(x, a, adv, old_logp, config, 0.0, 0.0, stats, 0), 300)
            fused = best_us(lambda: fused_step(updater, kernel, x, a, adv, old_logp, config, stats, 1, d_mu), 300)
            whole = best_us(lambda: whole_step(updater, kernel, x, a, adv, old_logp, config, stats, 2), 300)
            rounds.append((lean, fused, whole))
        for lean, fused, whole in rounds:
            print(
                f"1,024-row policy step: lean {lean:,.0f} us, loss fused {fused:,.0f} us ({lean / fused:.2f}x), "
                f"all in C++ {whole:,.0f} us ({lean / whole:.2f}x)"
            )


if __name__ == "__main__":
    main()
