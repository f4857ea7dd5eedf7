"""PPO's update: the clipped surrogate, the value loss, the entropy bonus and the compensate
regularizers, with the backward pass written out for the MLPs instead of autograd's, every
parameter a view into one flat buffer (one Adam step over it, one gradient norm), and no host
synchronisation per minibatch.

For the small MLPs of this project on a CPU, an autograd update is bound by per-op dispatch and
autograd bookkeeping, not by arithmetic; this one issues a few large ops per layer. The readable
autograd version of the same update lives in ``tests/ppo_oracle.py``, and tests/test_lean.py
checks this one against it (the same loss and gradients within float32 tolerance).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import nn

from calnet_core.learn.group import Group
from calnet_core.learn.ppo import PPOConfig, Rollout, explained_variance
from calnet_core.policy.nets import GaussianPolicy, ValueNet
from calnet_core.util.errors import ConfigError

SUPPORTED_ACTIVATIONS = (nn.Tanh, nn.ReLU, nn.ELU)
_ONE, _MINUS_ONE = torch.tensor(1.0), torch.tensor(-1.0)  # 0-dim operands of the in-place activation steps
_HALF_LOG_2_PI_E = 0.5 * math.log(2 * math.pi * math.e)  # a Gaussian's entropy per dimension, less log_std


def _linears(seq: nn.Sequential) -> list[nn.Linear]:
    return [m for m in seq if isinstance(m, nn.Linear)]


def supported(policy: GaussianPolicy, value: ValueNet) -> bool:
    """Whether the update can run these networks (tanh, ReLU or ELU MLPs)."""
    seqs = [policy.mean, value.net] + ([policy.gate] if policy.gate is not None else [])
    return all(isinstance(m, (nn.Linear, *SUPPORTED_ACTIVATIONS)) for seq in seqs for m in seq)


class _MLP:
    """Forward keeping each layer's output; backward writing weight and bias gradients in place.
    It holds detached views of the layers' weights, transposed weights and biases (taken once: a
    torch op on a parameter, even under no_grad, pays autograd's dispatch), so it is made after
    the parameters are views into their flat buffer, which the update then changes in place."""

    def __init__(self, seq: nn.Sequential):
        self.layers = _linears(seq)
        self.weights = [lin.weight.detach() for lin in self.layers]
        self.weights_t = [w.t() for w in self.weights]
        self.biases = [lin.bias.detach() for lin in self.layers]
        acts = [m for m in seq if not isinstance(m, nn.Linear)]
        self.activation = "tanh" if not acts or isinstance(acts[0], nn.Tanh) else "relu" if isinstance(acts[0], nn.ReLU) else "elu"
        self.tanh = self.activation == "tanh"
        self.scratch: dict[tuple[int, torch.Size], torch.Tensor] = {}  # 1 - h^2 of each hidden layer

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        outs = [x]
        last = len(self.layers) - 1
        for i in range(len(self.layers)):
            outs.append(self.hidden(i, outs[-1]) if i < last else torch.addmm(self.biases[i], outs[-1], self.weights_t[i]))
        return outs

    def hidden(self, i: int, x: torch.Tensor) -> torch.Tensor:
        """Hidden layer ``i``: its linear map and activation."""
        if self.activation == "relu":
            return torch.addmm(self.biases[i], x, self.weights_t[i]).clamp_(min=0.0)
        if self.activation == "elu":
            return torch.nn.functional.elu(torch.addmm(self.biases[i], x, self.weights_t[i]))
        # tanh z = 2 sigmoid(2 z) - 1: within 2e-7 of torch.tanh, which took 2.6x as long at
        # 1024 x 64 (benchmarks/lean_kernels.py); 2 z comes out of the addmm exactly
        s = torch.addmm(self.biases[i], x, self.weights_t[i], beta=2.0, alpha=2.0).sigmoid_()
        # -1 + 2 s in one pass instead of two: 2 s is exact, so it rounds as (2 s) - 1 does
        return torch.add(_MINUS_ONE, s, alpha=2.0, out=s)

    @staticmethod
    def weight_grad(lin: nn.Linear, x: torch.Tensor, d: torch.Tensor) -> None:
        """dW = d^T x, as the product with the wider result: for a first layer's few inputs, d^T x
        took 5x as long as (x^T d)^T at 1024 rows (torch.mm on MKL here is slow on narrow products)."""
        if lin.in_features < lin.out_features:
            lin.weight.grad.copy_(torch.mm(x.t(), d).t())
        else:
            torch.mm(d.t(), x, out=lin.weight.grad)

    def backward(self, outs: list[torch.Tensor], d: torch.Tensor) -> None:
        """``d``: the loss's gradient with respect to the MLP's output."""
        for i in range(len(self.layers) - 1, -1, -1):
            lin = self.layers[i]
            self.weight_grad(lin, outs[i], d)
            torch.sum(d, 0, out=lin.bias.grad)
            if i:
                d = d.mm(self.weights[i])
                h = outs[i]
                if self.tanh:  # 1 - h^2 into a buffer of the layer's: the same values, no allocations
                    key = (i, h.shape)
                    if key not in self.scratch:
                        self.scratch[key] = torch.empty_like(h)
                    hh = torch.mul(h, h, out=self.scratch[key])
                    d = d.mul_(torch.sub(_ONE, hh, out=hh))
                elif self.activation == "relu":
                    d = d.mul_(h > 0)
                else:  # elu'(z) = 1 for z > 0, else exp(z) = h + 1
                    d = d.mul_(torch.where(h > 0, _ONE, h + 1))


def _rows(order: torch.Tensor, *tensors: torch.Tensor) -> list[torch.Tensor]:
    """The tensors' rows in ``order``."""
    return [torch.index_select(t, 0, order) for t in tensors]


class _Stats:
    """What an update's minibatch steps keep for its statistics, a row each: the policy's surrogate,
    ratio and log ratio, log_std + c (the entropy's terms) and gate, and the value errors (or,
    clipped, the value loss). ``sums`` then takes each minibatch's surrogate, value loss, entropy,
    KL, clip fraction and mean gate as its own ops would have (a row's mean of a 2-D buffer is its
    1-D mean, to the bit) and adds them in the minibatches' order. With ``defer`` false (target_kl
    needs each minibatch's KL at once, a split by data averages it), the KL is taken at each step
    and written into ``kl``. A row is read only once its step wrote it."""

    def __init__(self, rows: int, m: int, action_size: int, gate: bool, defer: bool, clipped_value: bool):
        self.defer, self.clipped_value, self.count = defer, clipped_value, 0
        self.surrogate, self.ratio, self.log_ratio, self.value_err = (torch.empty(rows, m) for _ in range(4))
        self.gate = torch.empty(rows, m) if gate else None
        self.entropy = torch.empty(rows, action_size)
        self.value_loss = torch.empty(rows)  # a clipped value loss, written at its step
        self.kl = torch.empty(rows)

    def next_row(self) -> int:
        self.count += 1
        return self.count - 1

    def approx_kl(self, row: int) -> torch.Tensor:
        return ((self.ratio[row] - 1) - self.log_ratio[row]).mean()

    def sums(self, clip_range: float, runs_policy: bool, runs_value: bool) -> torch.Tensor:
        k = self.count
        zero = torch.zeros(k)
        if runs_policy:
            ratio_minus_one = self.ratio[:k] - 1
            surrogate, entropy = self.surrogate[:k].mean(1), self.entropy[:k].sum(1)
            kl = (ratio_minus_one - self.log_ratio[:k]).mean(1) if self.defer else self.kl[:k]
            clip_fraction = (ratio_minus_one.abs() > clip_range).float().mean(1)
            gate = self.gate[:k].mean(1) if self.gate is not None else zero
        else:
            surrogate = entropy = clip_fraction = gate = zero
            kl = zero if self.defer else self.kl[:k]
        value_loss = zero
        if runs_value:
            value_loss = self.value_loss[:k] if self.clipped_value else 0.5 * self.value_err[:k].square().mean(1)
        columns = torch.stack([surrogate, value_loss, entropy, kl, clip_fraction, gate], dim=1)
        total = torch.zeros(6)
        for row in columns:  # in the minibatches' order, as a running sum would
            total += row
        return total


class FlatAdam:
    """Adam (PyTorch's formula, betas 0.9 and 0.999) over one flat parameter buffer, or over the
    slice ``part`` of it: five in-place ops a step. It stands in for ``torch.optim.Adam``, whose
    first construction in a process imports TorchDynamo (about 1.3 s of every training's and every
    worker's start-up here), and whose fused step on this buffer takes twice as long.
    ``state_dict`` and ``load_state_dict`` keep ``torch.optim.Adam``'s layout, so a checkpoint of
    either resumes with this one."""

    def __init__(
        self, param: torch.Tensor, lr: float, eps: float = 1e-5, betas: tuple[float, float] = (0.9, 0.999), part: slice | None = None
    ):
        self.param, self.lr, self.eps, self.betas, self.part = param, lr, eps, betas, part
        mine = param.data if part is None else param.data[part]
        self.steps = 0
        self.exp_avg, self.exp_avg_sq = torch.zeros_like(mine), torch.zeros_like(mine)
        self._denom = torch.empty_like(mine)

    def step(self) -> None:
        assert self.param.grad is not None
        data, grad, (beta1, beta2) = self.param.data, self.param.grad, self.betas
        if self.part is not None:
            data, grad = data[self.part], grad[self.part]
        self.steps += 1
        self.exp_avg.lerp_(grad, 1 - beta1)
        self.exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
        correction1, correction2 = 1 - beta1**self.steps, 1 - beta2**self.steps
        torch.sqrt(self.exp_avg_sq, out=self._denom).div_(math.sqrt(correction2)).add_(self.eps)
        data.addcdiv_(self.exp_avg, self._denom, value=-self.lr / correction1)

    def state_dict(self) -> dict[str, Any]:
        return {
            "state": {0: {"step": torch.tensor(float(self.steps)), "exp_avg": self.exp_avg.clone(), "exp_avg_sq": self.exp_avg_sq.clone()}},
            "param_groups": [{"lr": self.lr, "betas": list(self.betas), "eps": self.eps, "params": [0]}],
        }

    def load_state_dict(self, saved: dict[str, Any]) -> None:
        group, state = saved["param_groups"][0], saved["state"].get(0)
        self.lr, self.eps, self.betas = float(group["lr"]), float(group["eps"]), tuple(group["betas"])
        if state is None:  # saved before its first step
            self.steps = 0
            self.exp_avg.zero_()
            self.exp_avg_sq.zero_()
            return
        self.steps = int(state["step"])
        self.exp_avg.copy_(state["exp_avg"])
        self.exp_avg_sq.copy_(state["exp_avg_sq"])


class LeanUpdater:
    """Owns the flat parameter and gradient buffers of one module's policy and value networks
    and the Adam state over them. Build it once per training run; the networks' parameters
    become views into the flat buffer (their values are unchanged).

    With a ``group`` of processes (``calnet_core.learn.group``) the update is shared in one of two
    ways (``split``):

    - ``"data"``: each process holds its share of every minibatch (its own environments'
      samples); each minibatch's gradient and KL are averaged over the processes, which then all
      take the same clip and Adam step;
    - ``"networks"`` (two processes): the processes first swap their rollouts, so that each holds
      the whole batch, and then split the update by network: rank 0 updates the policy (with its
      gate and ``log_std``), rank 1 the value network, each on whole minibatches in the same
      shuffled order. Each minibatch they swap only their gradient's norm (for the clip over the
      whole gradient) and the policy's KL (for ``target_kl``); at the end of the update, the
      weights of the network each updated. Every process then holds the same weights, bit for bit,
      and the update is the one-process update on the whole batch (up to the rounding of the
      gradient norm's sum)."""

    def __init__(self, policy: GaussianPolicy, value: ValueNet, learning_rate: float, group: Group | None = None, split: str = "data"):
        if not supported(policy, value):
            raise ConfigError("PPO's update expects tanh, relu or elu networks, found another activation")
        if split not in ("data", "networks"):
            raise ConfigError(f"worker_split expects 'data' or 'networks', found {split!r}")
        if group is not None and split == "networks" and group.size != 2:
            raise ConfigError(
                f"worker_split = 'networks' splits the update between the policy and the value "
                f"network: expected workers = 2, found {group.size}"
            )
        self.policy, self.value = policy, value
        params = [*policy.parameters(), *value.parameters()]
        self.flat = nn.Parameter(torch.cat([p.detach().reshape(-1) for p in params]))
        self.flat.grad = torch.zeros_like(self.flat)
        offset = 0
        for p in params:
            n = p.numel()
            p.data = self.flat.data[offset : offset + n].view_as(p)
            p.grad = self.flat.grad[offset : offset + n].view_as(p)
            offset += n
        self.group = group
        self.split = split if group is not None else "data"
        policy_size = sum(p.numel() for p in policy.parameters())
        # the slice of the flat buffer this process updates, and which networks it runs
        self.part: slice | None = None
        self.runs_policy = self.runs_value = True
        if self.split == "networks":
            assert group is not None
            self.part = slice(0, policy_size) if group.rank == 0 else slice(policy_size, None)
            self.runs_policy, self.runs_value = group.rank == 0, group.rank == 1
        self.optimizer = FlatAdam(self.flat, learning_rate, part=self.part)
        self._grad = self.flat.grad if self.part is None else self.flat.grad[self.part]  # the gradient this process writes
        self._zero = torch.zeros(())
        # split by data: each minibatch's gradient (and KL) is averaged over the processes
        self.shared = torch.zeros(self.flat.numel() + 1) if self.split == "data" and group is not None else None
        self.mean_mlp, self.value_mlp = _MLP(policy.mean), _MLP(value.net)
        self.gate_mlp = _MLP(policy.gate) if policy.gate is not None else None

    def set_learning_rate(self, lr: float) -> None:
        self.optimizer.lr = lr

    def release(self) -> None:
        """Give each parameter its own storage again, as a module loaded from its file has. A view into
        the flat buffer can sit off the alignment of a fresh tensor, and some CPU kernels then round
        differently in the last bit: the trained module would act a little unlike its own file."""
        for p in [*self.policy.parameters(), *self.value.parameters()]:
            p.data = p.data.clone()
            p.grad = None

    def update(
        self,
        rollout: Rollout,
        advantages: torch.Tensor,
        returns: torch.Tensor,
        config: PPOConfig,
        generator: torch.Generator,
        gate_sparsity: float = 0.0,
        output_l2: float = 0.0,
    ) -> dict[str, float]:
        """``config.epochs`` passes of clipped-surrogate minibatch updates.
        Split by networks, ``rollout`` is this process's share and ``generator`` draws the
        minibatch order, which must be the same in both processes."""
        with torch.no_grad():
            if self.split == "networks":
                rollout, advantages, returns = self._whole_batch(rollout, advantages, returns)
            return self._update(rollout, advantages, returns, config, generator, gate_sparsity, output_l2)

    def _whole_batch(self, rollout: Rollout, advantages: torch.Tensor, returns: torch.Tensor) -> tuple[Rollout, torch.Tensor, torch.Tensor]:
        """Every process's rollout side by side on the environment axis, in rank order (split by
        networks): one exchange of the fields packed into one float32 array."""
        assert self.group is not None
        columns = [rollout.log_probs, rollout.values, rollout.rewards, rollout.dones, advantages, returns]
        fields = (rollout.policy_in, rollout.actions, rollout.value_in, *(c[..., None] for c in columns))
        widths = [f.shape[-1] for f in fields]
        packed = torch.cat(fields, dim=-1).numpy()
        whole = torch.from_numpy(np.concatenate(list(self.group.allgather("rollout", packed)), axis=1))
        policy_in, actions, value_in, *rest = torch.split(whole, widths, dim=-1)
        log_probs, values, rewards, dones, adv, ret = (c[..., 0] for c in rest)
        return Rollout(policy_in, value_in, actions, log_probs, values, rewards, dones), adv, ret

    def _update(
        self,
        rollout: Rollout,
        advantages: torch.Tensor,
        returns: torch.Tensor,
        config: PPOConfig,
        generator: torch.Generator,
        gate_sparsity: float,
        output_l2: float,
    ) -> dict[str, float]:
        flat = lambda x: x.reshape(-1, *x.shape[2:])  # noqa: E731 - (T, N, ...) -> (T*N, ...)
        p_in, v_in, acts = flat(rollout.policy_in), flat(rollout.value_in), flat(rollout.actions)
        old_logp, old_v, adv, ret = flat(rollout.log_probs), flat(rollout.values), flat(advantages), flat(returns)
        n, m = p_in.shape[0], config.minibatch_size
        per_epoch = n // m
        # each minibatch's statistics, taken at the end of the update from what its steps kept (unless
        # target_kl needs the KL at once): the same values, without a dozen small ops a minibatch
        stats = _Stats(
            config.epochs * per_epoch,
            m,
            acts.shape[1],
            self.gate_mlp is not None,
            defer=config.target_kl is None and self.shared is None,
            clipped_value=config.clip_value is not None,
        )
        stop = False
        for _ in range(config.epochs):
            order = torch.randperm(n, generator=generator)
            # the epoch's minibatches as slices of its buffers gathered once in shuffled order: the
            # same values as gathering each minibatch (x[idx] took 4x an index_select of the rows)
            if self.runs_policy:
                e_p_in, e_acts, e_adv, e_logp = _rows(order, p_in, acts, adv, old_logp)
            if self.runs_value:
                e_v_in, e_ret = _rows(order, v_in, ret)
                e_old_v = _rows(order, old_v)[0] if config.clip_value is not None else old_v
            for start in range(0, n - m + 1, m):
                mb = slice(start, start + m)
                self._grad.zero_()
                row = stats.next_row()
                if self.runs_policy:
                    self._policy_step(e_p_in[mb], e_acts[mb], e_adv[mb], e_logp[mb], config, gate_sparsity, output_l2, stats, row)
                if self.runs_value:
                    self._value_step(e_v_in[mb], e_ret[mb], e_old_v[mb] if config.clip_value is not None else None, config, stats, row)
                scale, approx_kl = self._combine(
                    stats.approx_kl(row) if self.runs_policy and not stats.defer else self._zero, config.max_grad_norm
                )
                self._grad.mul_(scale)
                self.optimizer.step()
                if not stats.defer:
                    stats.kl[row] = approx_kl
                if config.target_kl is not None and float(approx_kl) > 1.5 * config.target_kl:
                    stop = True
                    break
            if stop:
                break
        sums = stats.sums(config.clip_range, self.runs_policy, self.runs_value)
        if self.split == "networks":
            sums = self._swap_results(sums)
        means = (sums / max(stats.count, 1)).tolist()
        out = dict(zip(("policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction"), means[:5], strict=True))
        if self.gate_mlp is not None:
            out["gate"] = means[5]
        out["explained_variance"] = explained_variance(old_v, ret)
        return out

    def _policy_step(
        self,
        x: torch.Tensor,
        a: torch.Tensor,
        mb_adv: torch.Tensor,
        old_logp: torch.Tensor,
        config: PPOConfig,
        gate_sparsity: float,
        output_l2: float,
        stats: _Stats,
        row: int,
    ) -> None:
        """One minibatch's policy gradient (and its gate's and log_std's) into the flat gradient; what
        its statistics need (the surrogate, ratio, log ratio, entropy and mean gate) into ``stats``."""
        m, eps, log_std = x.shape[0], config.clip_range, self.policy.log_std
        action_size = a.shape[1]
        # -A, normalized: (mean - A) / (std + eps) is -((A - mean) / (std + eps)) to the bit
        neg_adv = (mb_adv.mean() - mb_adv) / (mb_adv.std() + 1e-8) if config.normalize_advantages else -mb_adv
        # policy: mean = g * mu, log pi = sum(-z^2 / 2 - log_std) - const
        mu_outs = self.mean_mlp.forward(x)
        mu = mu_outs[-1]
        gate_outs = None
        if self.gate_mlp is not None:
            gate_outs = self.gate_mlp.forward(x[:, : self.policy.gate_inputs])
            g = torch.sigmoid(gate_outs[-1])
            mean = g * mu
        else:
            mean = mu
        inv_std = torch.exp(-log_std)
        z = (a - mean) * inv_std
        z2 = z.square()
        logp = (-0.5 * z2 - log_std).sum(-1) - 0.5 * action_size * math.log(2 * math.pi)
        log_ratio = torch.sub(logp, old_logp, out=stats.log_ratio[row])
        ratio = torch.exp(log_ratio, out=stats.ratio[row])
        clipped = ratio.clamp(1 - eps, 1 + eps)
        unclipped_term, clipped_term = neg_adv * ratio, neg_adv * clipped
        torch.maximum(unclipped_term, clipped_term, out=stats.surrogate[row])
        # d surrogate / d ratio: -A where the unclipped term is the max (in range the two are equal)
        active = unclipped_term >= clipped_term
        d_logp = torch.where(active, unclipped_term, 0.0).div_(m)
        d_mean = (d_logp[:, None] * z) * inv_std  # d log pi / d mean = z / std
        if output_l2:
            d_mean = d_mean + (2.0 * output_l2 / m) * mean
        # d log pi / d log_std = z^2 - 1; the entropy term is -ent_coef * sum(log_std + c)
        torch.sum(d_logp[:, None] * z2.sub_(1.0), 0, out=log_std.grad)
        if config.ent_coef:
            log_std.grad.sub_(config.ent_coef)
        if gate_outs is not None:
            d_mu = d_mean * g
            d_g = (d_mean * mu).sum(-1, keepdim=True)
            if gate_sparsity:
                d_g = d_g + gate_sparsity / m
            self.gate_mlp.backward(gate_outs, d_g * g * (1.0 - g))
            stats.gate[row].copy_(g[:, 0])
        else:
            d_mu = d_mean
        self.mean_mlp.backward(mu_outs, d_mu)
        torch.add(log_std, _HALF_LOG_2_PI_E, out=stats.entropy[row])

    def _value_step(
        self, x: torch.Tensor, mb_ret: torch.Tensor, mb_old_v: torch.Tensor | None, config: PPOConfig, stats: _Stats, row: int
    ) -> None:
        """One minibatch's value gradient into the flat gradient; its errors (or, clipped, its loss)
        into ``stats``. The loss: vf_coef * 0.5 * mean (v - R)^2, optionally clipped like the policy."""
        m = x.shape[0]
        v_outs = self.value_mlp.forward(x)
        v = v_outs[-1].squeeze(-1)
        if mb_old_v is not None:
            err = v - mb_ret
            clip = config.clip_value
            v_clipped = mb_old_v + (v - mb_old_v).clamp(-clip, clip)
            err_clipped = v_clipped - mb_ret
            use_raw = err.square() >= err_clipped.square()
            in_range = (v - mb_old_v).abs() <= clip
            d_v = torch.where(use_raw, err, torch.where(in_range, err_clipped, torch.zeros_like(err)))
            stats.value_loss[row] = 0.5 * torch.maximum(err.square(), err_clipped.square()).mean()
        else:
            d_v = torch.sub(v, mb_ret, out=stats.value_err[row])
        self.value_mlp.backward(v_outs, (config.vf_coef / m) * d_v[:, None])

    def _combine(self, approx_kl: torch.Tensor, max_grad_norm: float) -> tuple[torch.Tensor, torch.Tensor]:
        """The gradient's clip factor (global norm over the whole flat gradient) and the KL, the same in
        every process: averaged over the processes split by data, swapped split by networks."""
        if self.split == "networks":
            assert self.group is not None and self.part is not None
            # each process's norm of its part and rank 0's KL; the whole norm from both, in rank order
            mine = torch.stack([torch.linalg.vector_norm(self.flat.grad[self.part]), approx_kl])
            rows = self.group.allgather("grad", mine.numpy())
            norm = math.sqrt(float(rows[0, 0]) ** 2 + float(rows[1, 0]) ** 2)
            return torch.tensor(min(max_grad_norm / (norm + 1e-6), 1.0)), torch.tensor(rows[0, 1])
        if self.group is not None:  # split by data: the mean over the processes, the same in each
            assert self.shared is not None
            self.shared[:-1].copy_(self.flat.grad)
            self.shared[-1] = approx_kl
            self.group.mean_("grad", self.shared)
            self.flat.grad.copy_(self.shared[:-1])
            approx_kl = self.shared[-1].clone()
        norm = torch.linalg.vector_norm(self.flat.grad)
        return torch.clamp(max_grad_norm / (norm + 1e-6), max=1.0), approx_kl

    def _swap_results(self, sums: torch.Tensor) -> torch.Tensor:
        """Split by networks, after the last minibatch: each process takes the other's weights (the
        network it updated) and statistics (rank 0's of the policy, rank 1's value loss)."""
        assert self.group is not None and self.part is not None
        weights = self.group.allgather("grad", self.flat.data.numpy())
        cut = self.part.stop if self.group.rank == 0 else self.part.start
        if self.group.rank == 0:
            self.flat.data[cut:] = torch.from_numpy(weights[1, cut:])
        else:
            self.flat.data[:cut] = torch.from_numpy(weights[0, :cut])
        rows = self.group.allgather("grad", sums.numpy())
        out = torch.from_numpy(rows[0].copy())
        out[1] = float(rows[1, 1])
        return out
