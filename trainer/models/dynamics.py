"""A learned dynamics model: an ensemble of small MLPs predicting Δobs from (obs, action).

Fitted on a library's stored pretraining transitions, it lets a selection roll a skill's policy
out with no environment samples (``trainer.models.imagine``). Members differ by their initialisation and
by the order they see the data; their disagreement is the model's uncertainty. Inputs are
normalised by the env's observation box, targets by the per-dimension spread of Δobs, so one
learning rate serves envs whose units differ by orders of magnitude (planar: tens; Fetch: cm).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from typing import Any, Protocol

import torch
from torch import nn

from trainer.agents.nets import BoxNormalizer, fold_input_affine, mlp

log = logging.getLogger(__name__)

# ``progress(step, total) -> go on?`` of a fit: gradient steps done over all members.
FitProgressFn = Callable[[int, int], bool]
PROGRESS_EVERY = 50  # gradient steps between progress calls


class Dynamics(Protocol):
    """What rolling out inside a model needs (``DynamicsEnsemble`` satisfies it)."""

    @property
    def members(self) -> int: ...

    def __call__(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """next obs (E, B, o) from obs (E, B, o) and action (E, B, a)."""
        ...


@dataclass(frozen=True)
class EnsembleShape:
    obs_dim: int
    action_dim: int
    hidden: int = 128
    members: int = 5

    @classmethod
    def from_dict(cls, entry: Mapping[str, Any]) -> EnsembleShape:
        return cls(entry["obs_dim"], entry["action_dim"], entry["hidden"], entry["members"])


@dataclass(frozen=True)
class DynamicsConfig:
    """How the ensemble is fitted (seeded by ``seed``)."""

    hidden: int = 128
    members: int = 5
    steps: int = 3000  # gradient steps per member
    batch_size: int = 256
    lr: float = 1e-3
    holdout: float = 0.1  # fraction of transitions kept out to measure the error
    seed: int = 0

    def __post_init__(self) -> None:
        if self.members < 1 or self.hidden < 1 or self.steps < 0 or self.batch_size < 1:
            raise ValueError("need members, hidden, batch_size >= 1 and steps >= 0")
        if not 0.0 < self.holdout < 1.0:
            raise ValueError(f"holdout must be in (0, 1), got {self.holdout}")


class DynamicsEnsemble(nn.Module):
    """``members`` MLPs; ``forward(obs (E, B, o), action (E, B, a)) -> next obs (E, B, o)``:
    member e steps its own batch, so each member can follow its own imagined trajectory."""

    delta_scale: torch.Tensor

    def __init__(
        self, shape: EnsembleShape, low: torch.Tensor, high: torch.Tensor, delta_scale: torch.Tensor
    ) -> None:
        super().__init__()
        self.shape = shape
        self.normalize_obs = BoxNormalizer(low, high)
        self.register_buffer("delta_scale", delta_scale.clone().float())
        sizes = [shape.obs_dim + shape.action_dim, shape.hidden, shape.hidden, shape.obs_dim]
        self.nets = nn.ModuleList(mlp(sizes) for _ in range(shape.members))

    @property
    def members(self) -> int:
        return self.shape.members

    def normalized_delta(
        self, member: int, obs: torch.Tensor, action: torch.Tensor
    ) -> torch.Tensor:
        net = self.nets[member]
        out: torch.Tensor = net(torch.cat([self.normalize_obs(obs), action], dim=-1))
        return out

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        if obs.shape[0] != self.members or action.shape[0] != self.members:
            raise ValueError(f"need one batch per member ({self.members}), got {obs.shape[0]}")
        deltas = [self.normalized_delta(e, obs[e], action[e]) for e in range(self.members)]
        return obs + torch.stack(deltas) * self.delta_scale

    def stepper(self) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
        """``forward`` with the members' weights stacked once: every layer is one batched
        matrix product over the members, the observation box is folded into the first layer
        and the Δ scale into the last (an imagined rollout calls it at every step)."""
        layers = [[m for m in net.children() if isinstance(m, nn.Linear)] for net in self.nets]
        o = self.shape.obs_dim
        affine = self.normalize_obs.affine()
        firsts = [fold_input_affine(ls[0], *affine, slice(0, o)) for ls in layers]
        w_obs = torch.stack([w for w, _ in firsts])
        b_first = torch.stack([b for _, b in firsts])[:, None]
        w_act = torch.stack([ls[0].weight[:, o:].T for ls in layers])
        mid = [
            (
                torch.stack([ls[i].weight.T for ls in layers]),
                torch.stack([ls[i].bias for ls in layers])[:, None],
            )
            for i in range(1, len(layers[0]) - 1)
        ]
        scale = self.delta_scale
        w_last = torch.stack([ls[-1].weight.T * scale for ls in layers])
        b_last = torch.stack([ls[-1].bias * scale for ls in layers])[:, None]

        def step(obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
            h = torch.baddbmm(torch.baddbmm(b_first, obs, w_obs), action, w_act).relu_()
            for w, b in mid:
                h = torch.baddbmm(b, h, w).relu_()
            return torch.baddbmm(obs + b_last, h, w_last)

        return step

    def to_tensors(self) -> dict[str, torch.Tensor]:
        """The weights, safetensors-ready (no shared storage)."""
        return {k: v.detach().contiguous().clone() for k, v in self.state_dict().items()}

    @classmethod
    def from_tensors(
        cls, shape: EnsembleShape, tensors: Mapping[str, torch.Tensor]
    ) -> DynamicsEnsemble:
        model = cls(
            shape,
            tensors["normalize_obs.low"],
            tensors["normalize_obs.high"],
            tensors["delta_scale"],
        )
        model.load_state_dict(dict(tensors))
        return model.eval()


@dataclass
class FitReport:
    """Held-out errors of a fitted ensemble, in the units of the observation."""

    one_step_rmse: float  # of the ensemble mean's next observation
    r2: float  # of Δobs, pooled over dimensions (1 = perfect, 0 = predicting the mean Δ)
    member_rmse: list[float]
    n_train: int
    n_holdout: int
    wall_s: float
    # R^2 of the change of the features task rewards see (the discriminator's), where given:
    # the model error a library's metric recommendation is judged by (trainer.selection.default_metric).
    feature_r2: float | None = None

    @property
    def task_r2(self) -> float:
        return self.r2 if self.feature_r2 is None else self.feature_r2

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def dynamics_entry(
    cfg: DynamicsConfig, report: FitReport, multi_step: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """The manifest's ``dynamics`` entry of a fitted model: its fit config, held-out one-step
    errors and, where measured, its multi-step error on fresh rollouts
    (``trainer.models.imagine.rollout_error``)."""
    entry: dict[str, Any] = {"config": asdict(cfg), "held_out": report.to_dict()}
    if multi_step is not None:
        entry["multi_step"] = dict(multi_step)
    return entry


def fit_dynamics(
    obs: torch.Tensor,
    action: torch.Tensor,
    next_obs: torch.Tensor,
    low: torch.Tensor,
    high: torch.Tensor,
    cfg: DynamicsConfig | None = None,
    progress: FitProgressFn | None = None,
    features: Callable[[torch.Tensor], torch.Tensor] | None = None,
) -> tuple[DynamicsEnsemble, FitReport]:
    """Fit the ensemble on transitions (N, o), (N, a), (N, o); report held-out errors (also
    in ``features(obs)``, the space task rewards see, where given).

    ``progress`` is called every ``PROGRESS_EVERY`` gradient steps and at the end with the
    steps done and the total (members x steps); returning False stops the fit
    (``InterruptedError``).
    """
    cfg = cfg or DynamicsConfig()
    t0 = time.perf_counter()
    obs, action, next_obs = obs.float(), action.float(), next_obs.float()
    n = obs.shape[0]
    if action.shape[0] != n or next_obs.shape != obs.shape:
        raise ValueError("obs, action and next_obs must have one row per transition")
    n_hold = max(1, int(round(cfg.holdout * n)))
    if n - n_hold < 2:
        raise ValueError(f"need at least {n_hold + 2} transitions, got {n}")
    gen = torch.Generator().manual_seed(cfg.seed)
    perm = torch.randperm(n, generator=gen)
    hold, train = perm[:n_hold], perm[n_hold:]
    delta = next_obs - obs
    scale = delta[train].std(dim=0, unbiased=False).clamp_min(1e-6)
    shape = EnsembleShape(obs.shape[1], action.shape[1], cfg.hidden, cfg.members)
    torch.manual_seed(cfg.seed)  # the members' initialisation
    model = DynamicsEnsemble(shape, low, high, scale)
    target = delta / scale
    total = cfg.members * cfg.steps
    for e in range(cfg.members):
        params = list(model.nets[e].parameters())
        opt = torch.optim.Adam(params, lr=cfg.lr)
        for i in range(cfg.steps):
            idx = train[torch.randint(len(train), (cfg.batch_size,), generator=gen)]
            pred = model.normalized_delta(e, obs[idx], action[idx])
            loss = ((pred - target[idx]) ** 2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            done = e * cfg.steps + i + 1
            due = done % PROGRESS_EVERY == 0 or done == total
            if progress is not None and due and not progress(done, total):
                raise InterruptedError("fitting the dynamics model was stopped")
    model.eval()
    report = _held_out(model, obs[hold], action[hold], next_obs[hold], len(train), features)
    report.wall_s = round(time.perf_counter() - t0, 2)
    log.info(
        "dynamics: %d members, held-out one-step RMSE %.4g, R2 %.3f (%d transitions, %.1f s)",
        cfg.members,
        report.one_step_rmse,
        report.r2,
        n,
        report.wall_s,
    )
    return model, report


@torch.no_grad()
def _held_out(
    model: DynamicsEnsemble,
    obs: torch.Tensor,
    action: torch.Tensor,
    next_obs: torch.Tensor,
    n_train: int,
    features: Callable[[torch.Tensor], torch.Tensor] | None = None,
) -> FitReport:
    e = model.members
    pred = model(obs.expand(e, -1, -1), action.expand(e, -1, -1))  # (E, N, o)
    mean = pred.mean(dim=0)
    rmse = float(((mean - next_obs) ** 2).sum(dim=-1).mean().sqrt())
    members = [float(((p - next_obs) ** 2).sum(dim=-1).mean().sqrt()) for p in pred]
    report = FitReport(rmse, delta_r2(obs, next_obs, mean), members, n_train, obs.shape[0], 0.0)
    if features is not None:
        report.feature_r2 = delta_r2(features(obs), features(next_obs), features(mean))
    return report


def delta_r2(x: torch.Tensor, x_next: torch.Tensor, predicted: torch.Tensor) -> float:
    """R^2 of the predicted change x_next - x, pooled over dimensions (1 = perfect, 0 = the
    mean change)."""
    delta = x_next - x
    sst = float(((delta - delta.mean(dim=0)) ** 2).sum())
    sse = float(((predicted - x_next) ** 2).sum())
    return 1.0 - sse / sst if sst > 0 else (1.0 if sse == 0 else -math.inf)


@torch.no_grad()
def multi_step_rmse(model: Dynamics, obs_seq: torch.Tensor, action_seq: torch.Tensor) -> float:
    """Open-loop error after T steps: roll the ensemble mean along recorded actions.

    ``obs_seq`` (N, T + 1, o) and ``action_seq`` (N, T, a) are recorded trajectories; the model
    starts at obs_seq[:, 0] and its T-th prediction is compared with obs_seq[:, T].
    """
    e, x = model.members, obs_seq[:, 0]
    for t in range(action_seq.shape[1]):
        x = model(x.expand(e, -1, -1), action_seq[:, t].expand(e, -1, -1)).mean(dim=0)
    return float(((x - obs_seq[:, -1]) ** 2).sum(dim=-1).mean().sqrt())
