"""Graph Policy Gradient (GPG) policies: graph-convolutional Gaussian policies and an MLP baseline.

The policy follows Khan, Kumar & Ribeiro, "Large Scale Distributed Collaborative Unlabeled
Motion Planning with Graph Policy Gradients": every robot runs the same stack of graph filters

    Z = sum_{k=0}^{K-1} S^k X H_k,          X_{l+1} = sigma(Z_l),

over the robots' communication graph, so the joint policy is permutation equivariant
(relabelling robots relabels actions, Proposition 2) and local (a robot's action depends only
on robots within L*(K-1) hops), which is what lets weights trained with few robots run with many.

Inputs (produced by the world):

* ``features``   float [B, N, d]: each robot's flat local observation.
* ``neighbours`` int64 [B, N, D]: fixed-degree neighbour index local to each episode, column 0
  the robot itself, columns 1.. its nearest robots. Episodes are independent (block diagonal).

2-D inputs ([N, d] / [N, D]) are treated as one episode and give 2-D outputs.

`MLPPolicy` is the vanilla policy gradient baseline: same inputs and interface, no message
passing. Checkpoints are plain-type torch files loadable with ``weights_only=True``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from gpg_mujoco.resources import shipped_policy

__all__ = [
    "ACTIVATIONS",
    "CHECKPOINT_FORMAT",
    "KINDS",
    "GraphFilter",
    "GraphPolicy",
    "MLPPolicy",
    "PolicyConfig",
    "build_policy",
    "load_policy",
    "save_policy",
    "widen_inputs",
]

KINDS = ("gnn", "mlp")
ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}
LOG_STD_RANGE = (-10.0, 2.0)
CHECKPOINT_FORMAT = "gpg-mujoco-policy"
CHECKPOINT_VERSION = 1
# The output layer starts with small weights so the initial mean action is near zero and early
# exploration is governed by log_std rather than by random weights (standard for PPO/VPG).
_OUTPUT_INIT_SCALE = 0.1


# --------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PolicyConfig:
    """Architecture of a policy; everything needed to rebuild it from a checkpoint.

    kind:         "gnn" (GraphPolicy) or "mlp" (MLPPolicy, ignores `taps`).
    hidden:       widths of the hidden layers; the network has len(hidden)+1 layers.
    taps:         K, filter taps per graph-filter layer (K=1 means no communication).
    activation:   pointwise nonlinearity between layers.
    log_std_init: initial value of the state-independent Gaussian log standard deviation.
    squash:       bound the mean action inside the unit ball (radial tanh, direction kept).
                  The worlds saturate an action's norm at 1, so an unbounded mean can drift
                  far outside it, where the executed action, and so the return, no longer
                  depends on its size or on the sampling noise: policy gradient from scratch
                  stalls there. Off for the imitation-trained policies (their experts' labels
                  lie on the unit sphere, which a radial tanh only reaches at infinity).
    """

    kind: str = "gnn"
    hidden: tuple[int, ...] = (64, 64)
    taps: int = 3
    activation: str = "tanh"
    log_std_init: float = -0.5
    squash: bool = False

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"PolicyConfig.kind must be one of {KINDS}, got {self.kind!r}")
        if isinstance(self.hidden, int | str) or not isinstance(self.hidden, Sequence):
            raise ValueError(
                f"PolicyConfig.hidden must be a sequence of integers >= 1, got {self.hidden!r}"
            )
        hidden = tuple(self.hidden)
        if not all(isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in hidden):
            raise ValueError(
                f"PolicyConfig.hidden must contain integers >= 1, got {self.hidden!r}"
            )
        object.__setattr__(self, "hidden", hidden)
        if isinstance(self.taps, bool) or not isinstance(self.taps, int) or self.taps < 1:
            raise ValueError(f"PolicyConfig.taps must be an integer >= 1, got {self.taps!r}")
        if self.activation not in ACTIVATIONS:
            raise ValueError(
                f"PolicyConfig.activation must be one of {tuple(ACTIVATIONS)}, "
                f"got {self.activation!r}"
            )
        if not isinstance(self.squash, bool):
            raise ValueError(f"PolicyConfig.squash must be true or false, got {self.squash!r}")
        lo, hi = LOG_STD_RANGE
        if (
            isinstance(self.log_std_init, bool)
            or not isinstance(self.log_std_init, int | float)
            or not math.isfinite(self.log_std_init)
            or not lo <= self.log_std_init <= hi
        ):
            raise ValueError(
                f"PolicyConfig.log_std_init must be a finite number in [{lo}, {hi}], "
                f"got {self.log_std_init!r}"
            )
        object.__setattr__(self, "log_std_init", float(self.log_std_init))

    def to_dict(self) -> dict[str, Any]:
        """Plain-type dict (hidden as a list) safe for TOML/JSON and weights_only checkpoints."""
        d = dataclasses.asdict(self)
        d["hidden"] = list(self.hidden)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> PolicyConfig:
        """Inverse of `to_dict`; unknown keys are an error so typos do not pass silently."""
        if not isinstance(d, Mapping):
            raise ValueError(f"PolicyConfig.from_dict expects a mapping, got {type(d).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(
                f"PolicyConfig got unknown field(s) {unknown}; allowed fields: {sorted(known)}"
            )
        kwargs = dict(d)
        if "hidden" in kwargs and isinstance(kwargs["hidden"], list):
            kwargs["hidden"] = tuple(kwargs["hidden"])
        return cls(**kwargs)


# --------------------------------------------------------------------------------------------
# Graph filter
# --------------------------------------------------------------------------------------------


def flat_neighbour_index(neighbours: torch.Tensor, n_robots: int) -> torch.Tensor:
    """[B, N, D] episode-local index -> [B*N, D] index into the flattened [B*N] robots.

    Adding the offset b*N makes the B graphs one block-diagonal graph, so one gather serves
    all episodes at once.
    """
    b = neighbours.shape[0]
    if b == 1:  # one episode (every large-N rollout): no offsets to add
        return neighbours.long().reshape(n_robots, -1)
    offsets = torch.arange(b, device=neighbours.device, dtype=torch.long) * n_robots
    return (neighbours.long() + offsets.view(b, 1, 1)).reshape(b * n_robots, -1)


def graph_sum(x: torch.Tensor, flat_index: torch.Tensor) -> torch.Tensor:
    """A x for flattened robots x [B*N, F]: the sum of x over each robot's D index entries.

    A sum over fixed-size bags (1-D index + offsets): at 2-3x the speed of torch's 2-D bags.
    """
    rows, d = flat_index.shape
    return F.embedding_bag(flat_index.reshape(-1), x, _bag_offsets(rows, d, flat_index.device),
                           mode="sum")


@functools.lru_cache(maxsize=32)
def _bag_offsets(rows: int, d: int, device: torch.device) -> torch.Tensor:
    """Start of each robot's bag in the flat index (0, D, 2D, ...), built once per shape:
    a forward pass asks for the same offsets 2(K-1) times per layer. Read-only for callers.
    Built outside inference mode, so a tensor cached during evaluation can still be saved for
    backward by a later training pass."""
    with torch.inference_mode(False):
        return torch.arange(0, rows * d, d, device=device)


def graph_shift(x: torch.Tensor, flat_index: torch.Tensor) -> torch.Tensor:
    """S x = A x / D: the mean of x over each robot's D index entries.

    S is the row-normalised adjacency of the neighbour index (self loop included, repeated
    entries counted with multiplicity). Averaging rather than summing keeps S x on the same
    scale as x whatever the degree, so trained filter weights transfer across team sizes and
    sensing degrees, and the spectral radius of S is 1, so S^k x never blows up.
    """
    return graph_sum(x, flat_index).div_(flat_index.shape[1])  # in place: no second buffer


class GraphFilter(nn.Module):
    """Graph convolution Z = sum_{k<K} S^k X H_k + b (one layer of the paper's GNN).

    The taps are stored as one Linear over the concatenation [X, SX, ..., S^{K-1}X] (weight
    [out, K*in], block k is H_k^T), but evaluated as a sum of per-tap matmuls, which avoids
    materialising the concatenation (about 1.5x faster on CPU at N=10^4). When the output is
    narrower than the input (e.g. the action layer) the same filter is evaluated in Horner
    form Z = X H_0 + S(X H_1 + S(X H_2 + ...)), which gathers the narrow features instead of
    the wide ones. Both forms are the same linear map, computed with K-1 gathers. When D is
    a power of two the wide form sums (A^k X) and folds S^k = A^k / D^k into the matmul's
    scale, saving a pass over the wide features per tap: scaling by a power of two is exact,
    so the numbers are bit for bit those of dividing first. Other D divide first, so every
    checkpoint's actions stay exactly what they were when it was evaluated.
    """

    def __init__(self, in_features: int, out_features: int, taps: int) -> None:
        super().__init__()
        if taps < 1:
            raise ValueError(f"GraphFilter taps must be >= 1, got {taps}")
        self.in_features = in_features
        self.out_features = out_features
        self.taps = taps
        self.linear = nn.Linear(taps * in_features, out_features)

    def forward(self, x: torch.Tensor, flat_index: torch.Tensor) -> torch.Tensor:
        """x [B*N, in] and flat index [B*N, D] (see `flat_neighbour_index`) -> [B*N, out]."""
        if self.taps == 1:
            return self.linear(x)
        if self.out_features < self.in_features:
            return self._forward_horner(x, flat_index)
        fin, w, d = self.in_features, self.linear.weight, flat_index.shape[1]
        fold = (d & (d - 1)) == 0
        z = F.linear(x, w[:, :fin], self.linear.bias)
        shifted = x
        for tap in range(1, self.taps):
            # fold: A^tap X (exactly D^tap S^tap X); else S^tap X
            shifted = (graph_sum if fold else graph_shift)(shifted, flat_index)
            # In place: z is this layer's own buffer and no backward needs its old value;
            # the out-of-place addmm copied z into a fresh [B*N, out] buffer every tap.
            z.addmm_(shifted, w[:, tap * fin:(tap + 1) * fin].t(),
                     alpha=float(d) ** -tap if fold else 1.0)
        return z

    def _forward_horner(self, x: torch.Tensor, flat_index: torch.Tensor) -> torch.Tensor:
        k, fin, fout = self.taps, self.in_features, self.out_features
        # weight [out, K*in] -> per-tap blocks stacked as [K*out, in]
        w = self.linear.weight.view(fout, k, fin).transpose(0, 1).reshape(k * fout, fin)
        y = F.linear(x, w).view(-1, k, fout)
        z = y[:, k - 1]
        for tap in range(k - 2, -1, -1):
            z = y[:, tap] + graph_shift(z, flat_index)
        return z + self.linear.bias

    def extra_repr(self) -> str:
        return f"in={self.in_features}, out={self.out_features}, taps={self.taps}"


# --------------------------------------------------------------------------------------------
# Policies
# --------------------------------------------------------------------------------------------


def radial_tanh(x: torch.Tensor) -> torch.Tensor:
    """x * tanh(|x|) / |x| over the last dim: norm below 1, direction kept, ~x near 0."""
    r = x.norm(dim=-1, keepdim=True)
    scale = torch.where(r > 1e-4, torch.tanh(r) / r.clamp_min(1e-4), 1 - r * r / 3)
    return x * scale


class _GaussianPolicy(nn.Module):
    """Shared Gaussian head: mean from the subclass, learned state-independent log_std."""

    kind: str = ""

    def __init__(self, obs_dim: int, action_dim: int, log_std_init: float,
                 squash: bool = False) -> None:
        super().__init__()
        self.squash = bool(squash)
        if obs_dim < 1 or action_dim < 1:
            raise ValueError(
                f"obs_dim and action_dim must be >= 1, got obs_dim={obs_dim}, "
                f"action_dim={action_dim}"
            )
        self.obs_dim = int(obs_dim)
        self.action_dim = int(action_dim)
        self.log_std = nn.Parameter(torch.full((action_dim,), float(log_std_init)))

    # subclasses: [B, N, d] features (+ [B, N, D] neighbours) -> [B, N, a] mean
    def _mean(self, features: torch.Tensor, neighbours: torch.Tensor | None) -> torch.Tensor:
        raise NotImplementedError

    def _check(
        self, features: torch.Tensor, neighbours: torch.Tensor | None, need_graph: bool
    ) -> tuple[torch.Tensor, torch.Tensor | None, bool]:
        """Validate shapes, promote 2-D inputs to B=1; returns (features, neighbours, squeeze)."""
        if features.dim() not in (2, 3):
            raise ValueError(f"features must be [N, d] or [B, N, d], got {tuple(features.shape)}")
        if features.shape[-1] != self.obs_dim:
            raise ValueError(
                f"features last dim is {features.shape[-1]} but the policy expects "
                f"obs_dim={self.obs_dim}"
            )
        squeeze = features.dim() == 2
        if squeeze:
            features = features.unsqueeze(0)
        if not need_graph:  # the MLP baseline ignores the graph entirely
            return features, None, squeeze
        if neighbours is None:
            raise ValueError("GraphPolicy needs a neighbours index [B, N, D]")
        if squeeze:
            if neighbours.dim() != 2:
                raise ValueError(
                    f"2-D features need a 2-D neighbours index [N, D], got "
                    f"{tuple(neighbours.shape)}"
                )
            neighbours = neighbours.unsqueeze(0)
        elif neighbours.dim() != 3:
            raise ValueError(
                f"3-D features need a 3-D neighbours index [B, N, D], got "
                f"{tuple(neighbours.shape)}"
            )
        if neighbours.shape[:2] != features.shape[:2] or neighbours.shape[2] < 1:
            raise ValueError(
                f"neighbours shape {tuple(neighbours.shape)} does not match features shape "
                f"{tuple(features.shape)} (need [B, N, D] with D >= 1)"
            )
        if neighbours.dtype.is_floating_point or neighbours.dtype == torch.bool:
            raise ValueError(f"neighbours must be an integer tensor, got {neighbours.dtype}")
        n = features.shape[1]
        # Out-of-range entries would silently read another episode's robot after the b*N
        # offset, so they are an error rather than undefined behaviour.
        lo, hi = (int(neighbours.min()), int(neighbours.max())) if neighbours.numel() else (0, 0)
        if lo < 0 or hi >= n:
            raise ValueError(f"neighbours entries must lie in [0, {n}), got range [{lo}, {hi}]")
        return features, neighbours, squeeze

    def forward(
        self, features: torch.Tensor, neighbours: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Mean action [B, N, a] (or [N, a] for 2-D inputs)."""
        f, nb, squeeze = self._check(features, neighbours, need_graph=self.kind == "gnn")
        mean = self._mean(f, nb)
        if self.squash:
            mean = radial_tanh(mean)
        return mean.squeeze(0) if squeeze else mean

    def distribution(
        self, features: torch.Tensor, neighbours: torch.Tensor | None = None
    ) -> torch.distributions.Normal:
        """Per-robot, per-dimension independent Normal over actions (batch shape of the mean)."""
        mean = self.forward(features, neighbours)
        return torch.distributions.Normal(mean, self.log_std.exp().expand_as(mean))

    def log_prob(
        self, features: torch.Tensor, neighbours: torch.Tensor | None, actions: torch.Tensor,
        per_robot: bool = False,
    ) -> torch.Tensor:
        """Joint log-probability [B] (scalar for 2-D inputs) of the team's actions.

        The joint policy is the product of the robots' policies, so its log is the sum over
        robots and action dimensions; summing logs avoids the underflow of the product.
        `per_robot` keeps the robots apart: [B, N], each robot's log-probability.
        """
        return self.log_prob_of_mean(self.forward(features, neighbours), actions, per_robot)

    def log_prob_of_mean(self, mean: torch.Tensor, actions: torch.Tensor,
                         per_robot: bool = False) -> torch.Tensor:
        """`log_prob` for a mean already computed, so one forward pass can serve a loss that
        also needs the mean (the behaviour-cloning anchor of a GPG stage)."""
        if actions.shape != mean.shape:
            raise ValueError(
                f"actions shape {tuple(actions.shape)} does not match mean shape "
                f"{tuple(mean.shape)}"
            )
        log_std = self.log_std
        z = (actions - mean) * torch.exp(-log_std)
        lp = -0.5 * z.pow(2) - log_std - 0.5 * math.log(2.0 * math.pi)
        return lp.sum(dim=-1) if per_robot else lp.sum(dim=(-2, -1))

    def act(
        self,
        features: torch.Tensor,
        neighbours: torch.Tensor | None = None,
        deterministic: bool = False,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Sample (or take the mean of) actions without building a graph for autograd."""
        with torch.no_grad():
            mean = self.forward(features, neighbours)
            if deterministic:
                return mean
            noise = torch.randn(
                mean.shape, generator=generator, dtype=mean.dtype, device=mean.device
            )
            return mean + noise * self.log_std.exp()

    def entropy(self, n_robots: int = 1) -> torch.Tensor:
        """Entropy of the joint action distribution of `n_robots` robots (scalar tensor).

        The std is state independent, so the entropy needs no inputs: per robot it is
        sum_j (log_std_j + 0.5 log(2 pi e)), and robots are independent given the state.
        """
        per_robot = (self.log_std + 0.5 * math.log(2.0 * math.pi * math.e)).sum()
        return per_robot * n_robots


class GraphPolicy(_GaussianPolicy):
    """GPG policy: L = len(hidden)+1 graph filters, nonlinearity between, linear output mean.

    Shared weights across robots make the policy permutation equivariant; each layer looks
    K-1 hops further, so the receptive field is `receptive_hops` = L*(K-1) hops.
    """

    kind = "gnn"

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        hidden: Sequence[int] = (64, 64),
        taps: int = 3,
        activation: str = "tanh",
        log_std_init: float = -0.5,
        squash: bool = False,
    ) -> None:
        super().__init__(obs_dim, action_dim, log_std_init, squash)
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {tuple(ACTIVATIONS)}, got {activation!r}")
        widths = [self.obs_dim, *[int(h) for h in hidden], self.action_dim]
        self.taps = int(taps)
        self.layers = nn.ModuleList(
            GraphFilter(widths[i], widths[i + 1], self.taps) for i in range(len(widths) - 1)
        )
        self.activation = ACTIVATIONS[activation]()
        with torch.no_grad():
            self.layers[-1].linear.weight.mul_(_OUTPUT_INIT_SCALE)
            self.layers[-1].linear.bias.zero_()

    @property
    def receptive_hops(self) -> int:
        """Graph distance beyond which robots cannot influence a robot's action."""
        return len(self.layers) * (self.taps - 1)

    def _mean(self, features: torch.Tensor, neighbours: torch.Tensor | None) -> torch.Tensor:
        assert neighbours is not None
        b, n, _ = features.shape
        index = flat_neighbour_index(neighbours, n)
        x = features.reshape(b * n, -1)
        for i, layer in enumerate(self.layers):
            if i:
                x = self.activation(x)
            x = layer(x, index)
        return x.view(b, n, self.action_dim)


class MLPPolicy(_GaussianPolicy):
    """VPG baseline: the same per-robot network with no message passing (ignores neighbours).

    Takes the same constructor arguments as `GraphPolicy` so the two are interchangeable;
    `taps` is accepted and ignored.
    """

    kind = "mlp"

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        hidden: Sequence[int] = (64, 64),
        taps: int = 1,
        activation: str = "tanh",
        log_std_init: float = -0.5,
        squash: bool = False,
    ) -> None:
        super().__init__(obs_dim, action_dim, log_std_init, squash)
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {tuple(ACTIVATIONS)}, got {activation!r}")
        widths = [self.obs_dim, *[int(h) for h in hidden], self.action_dim]
        mods: list[nn.Module] = []
        for i in range(len(widths) - 1):
            if i:
                mods.append(ACTIVATIONS[activation]())
            mods.append(nn.Linear(widths[i], widths[i + 1]))
        self.net = nn.Sequential(*mods)
        last = self.net[-1]
        assert isinstance(last, nn.Linear)
        with torch.no_grad():
            last.weight.mul_(_OUTPUT_INIT_SCALE)
            last.bias.zero_()

    def _mean(self, features: torch.Tensor, neighbours: torch.Tensor | None) -> torch.Tensor:
        return self.net(features)


def build_policy(config: PolicyConfig, obs_dim: int, action_dim: int) -> nn.Module:
    """Construct the policy that `config` describes (weights from the current torch RNG)."""
    cls = GraphPolicy if config.kind == "gnn" else MLPPolicy
    return cls(
        obs_dim,
        action_dim,
        hidden=config.hidden,
        taps=config.taps,
        activation=config.activation,
        log_std_init=config.log_std_init,
        squash=config.squash,
    )


def widen_inputs(policy: nn.Module, config: PolicyConfig, extra: int) -> nn.Module:
    """A copy of `policy` (built from `config`) that takes `extra` more input features,
    appended after its own, with zero weights on them: its actions are those of `policy` on
    the old features, whatever the new ones hold. Lets a trained policy be fine-tuned on a
    layout that adds a trailing block (sensed robot velocities) instead of from scratch."""
    if isinstance(extra, bool) or not isinstance(extra, int) or extra < 1:
        raise ValueError(f"extra must be an integer >= 1 (input features), got {extra!r}")
    if getattr(policy, "kind", None) != config.kind:
        raise ValueError(f"policy is of kind {getattr(policy, 'kind', None)!r} but "
                         f"config.kind is {config.kind!r}")
    old = policy.obs_dim
    widened = build_policy(config, old + extra, policy.action_dim)
    key = "layers.0.linear.weight" if config.kind == "gnn" else "net.0.weight"
    taps = config.taps if config.kind == "gnn" else 1
    state = {k: v.detach().clone() for k, v in policy.state_dict().items()}
    weight = state[key].view(-1, taps, old)  # per tap: [out, in] blocks side by side
    state[key] = torch.cat([weight, weight.new_zeros(weight.shape[0], taps, extra)],
                           dim=2).reshape(weight.shape[0], taps * (old + extra))
    widened.load_state_dict(state, strict=True)
    return widened


# --------------------------------------------------------------------------------------------
# Checkpoints
# --------------------------------------------------------------------------------------------

_REQUIRED_KEYS = ("format", "version", "state_dict", "policy_config", "obs_dim", "action_dim",
                  "metadata")


def _plain(value: Any, where: str) -> Any:
    """Convert to types torch.load(weights_only=True) accepts; numpy values become Python."""
    if value is None or isinstance(value, bool | int | float | str | torch.Tensor):
        return value
    if isinstance(value, Mapping):
        return {str(k): _plain(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, Path):
        return str(value)
    tolist = getattr(value, "tolist", None)  # numpy scalars and arrays
    if callable(tolist):
        return _plain(tolist(), where)
    raise TypeError(
        f"{where} has type {type(value).__name__}; checkpoint metadata may hold only "
        "dict/list/str/int/float/bool/None/tensors"
    )


def save_policy(
    path: str | os.PathLike[str],
    policy: nn.Module,
    config: PolicyConfig,
    metadata: Mapping[str, Any] | None = None,
) -> Path:
    """Write a checkpoint atomically (temp file in the same dir + os.replace).

    A crash mid-write therefore never leaves a truncated checkpoint under `path`. Only plain
    types are stored so `load_policy` can use the safe weights_only unpickler. `metadata`
    should hold e.g. "observation_layout" (checked by `load_policy`), the task and the step.
    """
    kind = getattr(policy, "kind", None)
    if kind != config.kind:
        raise ValueError(f"policy is of kind {kind!r} but config.kind is {config.kind!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    checkpoint = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "state_dict": {k: v.detach().cpu().clone() for k, v in policy.state_dict().items()},
        "policy_config": config.to_dict(),
        "obs_dim": int(policy.obs_dim),
        "action_dim": int(policy.action_dim),
        "metadata": _plain(dict(metadata or {}), "metadata"),
    }
    atomic_torch_save(checkpoint, path)
    return path


def atomic_torch_save(obj: Any, path: Path) -> None:
    """torch.save to a temp file in the same folder, fsync, then rename over `path`.

    A kill at any moment leaves either the old file or the new one, never a torn one.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            torch.save(obj, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _normalise_layout(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _normalise_layout(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_normalise_layout(v) for v in value]
    return value


def _layout_diff(saved: Mapping[str, Any], expected: Mapping[str, Any]) -> list[str]:
    saved, expected = _normalise_layout(saved), _normalise_layout(expected)
    diffs = []
    for key in sorted(set(saved) | set(expected)):
        a = saved.get(key, "<missing>")
        b = expected.get(key, "<missing>")
        if a != b:
            diffs.append(f"{key}: checkpoint {a!r} vs expected {b!r}")
    return diffs


def load_policy(
    path: str | os.PathLike[str],
    expected_obs_dim: int | None = None,
    expected_layout: Mapping[str, Any] | None = None,
    map_location: str | torch.device = "cpu",
) -> tuple[nn.Module, dict[str, Any]]:
    """Rebuild a policy from `save_policy`'s file; returns (policy, checkpoint dict).

    `path` is a checkpoint file, or the bare name of a shipped policy ("single_integrator_5",
    see `resources.shipped_policies()`) when no file of that name exists here.

    Fails with ValueError (never a confusing shape error later) when the file is corrupt, a key
    is missing, or the checkpoint was trained on a different observation (obs_dim or
    metadata["observation_layout"] differing from `expected_layout`).
    """
    path = Path(path)
    if not path.exists():
        if len(path.parts) != 1:
            raise FileNotFoundError(f"checkpoint {path} does not exist")
        path = shipped_policy(str(path))  # a bare name: the shipped policy of that name
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # truncated zip, wrong pickle, disallowed type ...
        raise ValueError(
            f"{path} is not a gpg-mujoco checkpoint / is corrupt: {type(exc).__name__}: {exc}"
        ) from exc
    if not isinstance(ckpt, dict):
        raise ValueError(
            f"{path} is not a gpg-mujoco checkpoint / is corrupt: top level is "
            f"{type(ckpt).__name__}, not dict"
        )
    missing = [k for k in _REQUIRED_KEYS if k not in ckpt]
    if missing:
        raise ValueError(f"{path} is not a gpg-mujoco checkpoint: missing key(s) {missing}")
    if ckpt["format"] != CHECKPOINT_FORMAT:
        raise ValueError(
            f"{path} is not a gpg-mujoco checkpoint: format {ckpt['format']!r}, "
            f"expected {CHECKPOINT_FORMAT!r}"
        )
    version = ckpt["version"]
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise ValueError(f"{path} is not a usable gpg-mujoco checkpoint: version must be an "
                         f"integer in [1, {CHECKPOINT_VERSION}], got {version!r}")
    if ckpt["version"] > CHECKPOINT_VERSION:
        raise ValueError(
            f"{path} has checkpoint version {ckpt['version']}, newer than supported "
            f"{CHECKPOINT_VERSION}"
        )
    obs_dim, action_dim = ckpt["obs_dim"], ckpt["action_dim"]
    if expected_obs_dim is not None and obs_dim != expected_obs_dim:
        raise ValueError(
            f"{path}: checkpoint obs_dim={obs_dim} but the environment's observation has "
            f"obs_dim={expected_obs_dim}"
        )
    if expected_layout is not None:
        metadata = ckpt["metadata"] if isinstance(ckpt["metadata"], Mapping) else {}
        saved_layout = metadata.get("observation_layout")
        if not isinstance(saved_layout, Mapping):
            raise ValueError(
                f"{path}: checkpoint metadata has no observation_layout to compare with the "
                f"expected layout {dict(expected_layout)!r}"
            )
        diffs = _layout_diff(saved_layout, expected_layout)
        if diffs:
            raise ValueError(
                f"{path}: observation layout mismatch: " + "; ".join(diffs)
            )
    config = PolicyConfig.from_dict(ckpt["policy_config"])
    policy = build_policy(config, obs_dim, action_dim)
    try:
        policy.load_state_dict(ckpt["state_dict"], strict=True)
    except RuntimeError as exc:
        raise ValueError(
            f"{path}: state_dict does not match the policy config {config.to_dict()}: {exc}"
        ) from exc
    policy.to(map_location)
    return policy, ckpt
