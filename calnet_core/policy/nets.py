"""The networks of a module: a Gaussian MLP policy, a value MLP and an observation normalizer.

Everything here is a plain ``torch.nn.Module`` whose ``state_dict`` is a flat dict of tensors, so
a module file is just those tensors (safetensors) plus JSON metadata describing the shapes.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from typing import Annotated, Any, Literal

import numpy as np
import torch
from pydantic import BaseModel, Field
from torch import nn

from calnet_core.util.checks import MAX_LAYERS, MAX_WIDTH, STRICT

Activation = Literal["tanh", "relu", "elu"]
Init = Literal["orthogonal", "torch"]
_ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}


class NetConfig(BaseModel):
    """Shape of a module's networks."""

    model_config = STRICT
    hidden: tuple[Annotated[int, Field(gt=0, le=MAX_WIDTH)], ...] = Field(
        (64, 64), max_length=MAX_LAYERS, description="hidden layer widths of the policy and value MLPs"
    )
    activation: Activation = "tanh"
    init_log_std: float = Field(-0.5, ge=-20, le=5, description="initial log standard deviation of the Gaussian policy")
    out_init_scale: float = Field(0.01, ge=0, description="scale of the policy's last layer at init (0: start at a zero action)")
    init: Init = Field(
        "orthogonal",
        description=(
            "weight init: orthogonal (CleanRL, SB3's default; hidden gain sqrt(2), the last layer out_init_scale), or "
            "torch, PyTorch's own nn.Linear init for every layer (SB3's ortho_init=False; out_init_scale does not apply)"
        ),
    )
    gate: bool = Field(False, description="a learned relevance gate g(s) in [0, 1] multiplies the mean (compensate modules)")


def mlp(sizes: list[int], activation: Activation, out_scale: float, init: Init = "orthogonal") -> nn.Sequential:
    """An MLP, orthogonally initialized (CleanRL, SB3: hidden gain sqrt(2), last layer ``out_scale``,
    zero biases) or, with ``init="torch"``, as ``nn.Linear`` initializes itself."""
    layers: list[nn.Module] = []
    for i, (fan_in, fan_out) in enumerate(itertools.pairwise(sizes)):
        linear = nn.Linear(fan_in, fan_out)
        last = i == len(sizes) - 2
        if init == "orthogonal":
            nn.init.orthogonal_(linear.weight, out_scale if last else math.sqrt(2))
            nn.init.zeros_(linear.bias)
        layers.append(linear)
        if not last:
            layers.append(_ACTIVATIONS[activation]())
    return nn.Sequential(*layers)


_ACTIVATION_FNS = {nn.Tanh: torch.tanh, nn.ReLU: torch.relu, nn.ELU: nn.functional.elu}


def run_mlp(seq: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """``seq(x)`` without a module call per layer: the same ops (``F.linear`` is ``addmm`` for a
    batch of vectors), a fraction of the dispatch cost, which dominates for these small nets."""
    return FrozenMLP(seq)(x)


class FrozenMLP:
    """``run_mlp(seq, ·)`` with each layer's bias, transposed weight and activation looked up once,
    for a rollout, whose weights do not change while it runs (``run_mlp`` makes one per call). It
    holds views of the parameters, so it stays right while they change in place and must be made
    again if they are replaced. ``detached``: views that autograd does not see, for a caller that
    needs no gradient (an op on a parameter that requires grad pays autograd's dispatch even
    under no_grad: a third of a 32-row rollout call)."""

    def __init__(self, seq: nn.Sequential, detached: bool = False):
        self.layers: list[tuple[torch.Tensor, torch.Tensor, object]] = []
        for layer in seq:
            if isinstance(layer, nn.Linear):
                bias, weight = (layer.bias.detach(), layer.weight.detach()) if detached else (layer.bias, layer.weight)
                self.layers.append((bias, weight.t(), None))
            else:
                bias, weight_t, _ = self.layers[-1]
                self.layers[-1] = (bias, weight_t, _ACTIVATION_FNS[type(layer)])

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        for bias, weight_t, activation in self.layers:
            x = torch.addmm(bias, x, weight_t) if x.dim() == 2 else nn.functional.linear(x, weight_t.t(), bias)
            if activation is not None:
                x = activation(x)  # type: ignore[operator]
        return x


def merge_moments(mean: Any, var: Any, count: Any, b_mean: Any, b_var: Any, b_count: Any) -> tuple[Any, Any, Any]:
    """Running moments (mean, variance, count) with a batch's folded in: Chan et al.'s parallel
    update, for arrays or numbers. Returns the new mean, variance and count."""
    delta = b_mean - mean
    total = count + b_count
    m2 = var * count + b_var * b_count + delta**2 * count * b_count / total
    return mean + delta * b_count / total, m2 / total, total


class RunningNorm(nn.Module):
    """Running mean and variance of inputs (parallel Welford), saved as buffers with the module."""

    def __init__(self, size: int, clip: float = 10.0, eps: float = 1e-8):
        super().__init__()
        self.register_buffer("mean", torch.zeros(size, dtype=torch.float64))
        self.register_buffer("var", torch.ones(size, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(1e-4, dtype=torch.float64))
        self.clip = clip
        self.eps = eps
        self._views: tuple[tuple, tuple[np.ndarray, ...]] | None = None

    @torch.no_grad()
    def update(self, x: np.ndarray | torch.Tensor) -> None:
        self.merge(*self.moments(x))

    def moments(self, x: np.ndarray | torch.Tensor) -> tuple[np.ndarray, np.ndarray, int]:
        """A batch's mean, variance and count, the part of ``update`` that sees the data."""
        batch = np.asarray(x, dtype=np.float64).reshape(-1, self.mean.shape[0])
        # batch.mean(0) and batch.var(0) as numpy computes them (the same reductions, so the same
        # values), without their wrappers' cost, paid at every step of a rollout
        n = batch.shape[0]
        mean = np.add.reduce(batch, axis=0) / n
        deviation = batch - mean
        np.multiply(deviation, deviation, out=deviation)
        return mean, np.add.reduce(deviation, axis=0) / n, n

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """numpy views of the mean, variance and count buffers: made once and again only when a
        buffer was replaced (``nn.Module``'s buffer lookup and ``.numpy()`` cost more than the
        arithmetic on arrays this small, and a rollout takes them at every step)."""
        b = self._buffers
        tensors = (b["mean"], b["var"], b["count"])
        key = tuple((id(t), t.data_ptr()) for t in tensors)  # type: ignore[union-attr]
        if self._views is None or self._views[0] != key:
            self._views = (key, tuple(t.numpy() for t in tensors))  # type: ignore[union-attr]
        return self._views[1]

    def merge(self, b_mean: np.ndarray, b_var: np.ndarray, b_count: float) -> None:
        """Fold a batch's moments into the running ones (Chan et al.'s parallel update), in numpy
        on views of the buffers: a rollout merges at every step, and a torch op costs several
        numpy ones on arrays this small."""
        mean, var, cnt = self.arrays()
        mean[...], var[...], cnt[...] = merge_moments(mean, var, float(cnt), b_mean, b_var, b_count)  # numpy views of the buffers

    def copy_moments(self, other: RunningNorm) -> None:
        """Take ``other``'s mean, variance and count (numpy copies into the buffers)."""
        for mine, theirs in zip(self.arrays(), other.arrays(), strict=True):
            np.copyto(mine, theirs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dtype == torch.float32 and x.device.type == "cpu" and not x.requires_grad:
            return torch.from_numpy(self.normalize_np(x.numpy()))  # the rollout's and the cascade's case
        z = (x - self.mean.to(x.dtype)) / torch.sqrt(self.var.to(x.dtype) + self.eps)
        return z.clamp(-self.clip, self.clip)

    def normalize_np(self, x: np.ndarray) -> np.ndarray:
        """The torch arithmetic of ``forward`` on a float32 array, with numpy for the per-row part:
        the same values bit for bit, at a fraction of the per-call cost (a rollout normalizes at
        every step). The square root stays torch's, which differs from numpy's by an ulp for some
        values; the variance's cast and the epsilon are numpy's, the same float32 operations."""
        mean64, var64, _ = self.arrays()
        mean, var = mean64.astype(np.float32), var64.astype(np.float32)
        var += np.float32(self.eps)
        std = torch.sqrt_(torch.from_numpy(var)).numpy()
        z = np.subtract(x, mean, dtype=np.float32)
        z /= std
        np.maximum(z, -self.clip, out=z)
        return np.minimum(z, self.clip, out=z)


class GaussianPolicy(nn.Module):
    """a ~ N(mu(x), diag(exp(log_std))): an MLP mean and a state-independent log std.

    With ``config.gate`` the mean is g(s) * mlp(x), where g(s) = sigmoid(gate_mlp(s)) sees only the
    first ``gate_inputs`` entries of x (a compensate module's own state s_i, not a_{i-1}): a
    module can then be exactly quiet where its attribute is not at stake.
    """

    def __init__(self, in_size: int, action_size: int, config: NetConfig, gate_inputs: int | None = None):
        super().__init__()
        self.mean = mlp([in_size, *config.hidden, action_size], config.activation, config.out_init_scale, config.init)
        self.log_std = nn.Parameter(torch.full((action_size,), float(config.init_log_std)))
        self.gate_inputs = gate_inputs if gate_inputs is not None else in_size
        self.gate = mlp([self.gate_inputs, *config.hidden, 1], config.activation, 0.01, config.init) if config.gate else None

    def gate_value(self, x: torch.Tensor) -> torch.Tensor | None:
        """g(s) in [0, 1], shape (..., 1), or None for an ungated policy."""
        return None if self.gate is None else torch.sigmoid(run_mlp(self.gate, x[..., : self.gate_inputs]))

    def mean_and_gate(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        mean, gate = run_mlp(self.mean, x), self.gate_value(x)
        return (mean if gate is None else gate * mean), gate

    def frozen_mean(self) -> Callable[[torch.Tensor], torch.Tensor]:
        """``mean_and_gate(x)[0]`` for batches of vectors while the weights stay as they are (a
        rollout), with no gradient: the layers are looked up once (``FrozenMLP``), the values are
        the same."""
        mean = FrozenMLP(self.mean, detached=True)
        if self.gate is None:
            return mean
        gate, k = FrozenMLP(self.gate, detached=True), self.gate_inputs
        return lambda x: torch.sigmoid(gate(x[..., :k])) * mean(x)

    def log_prob(self, x: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """log pi(action | x), summed over action dimensions, and the mean it came from."""
        mean, _ = self.mean_and_gate(x)
        return gaussian_log_prob(mean, self.log_std, action), mean

    def entropy(self) -> torch.Tensor:
        """Entropy of the diagonal Gaussian; state-independent, like the log std."""
        return (self.log_std + 0.5 * math.log(2 * math.pi * math.e)).sum()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.mean_and_gate(x)[0]


class ValueNet(nn.Module):
    def __init__(self, in_size: int, config: NetConfig):
        super().__init__()
        self.net = mlp([in_size, *config.hidden, 1], config.activation, 1.0, config.init)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return run_mlp(self.net, x).squeeze(-1)


def gaussian_log_prob(mean: torch.Tensor, log_std: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """Log density of a diagonal Gaussian, summed over action dimensions (written out: it is
    several times cheaper than torch.distributions for small batches)."""
    z = (action - mean) * torch.exp(-log_std)
    return (-0.5 * z.square() - log_std).sum(-1) - 0.5 * action.shape[-1] * math.log(2 * math.pi)
