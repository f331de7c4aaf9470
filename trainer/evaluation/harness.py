"""Zero-shot evaluation harness: which skill does each method pick, and what does it return?

For one library and one single-reward task, every method picks a skill (IRM methods with no
environment samples; the env baselines by rolling skills out), the picked skill is rolled out
with the deterministic policy, and its episode return is recorded. Over ``seeds`` selection
seeds we report mean ± standard error, the env steps each method used, the oracle (best return
of a dense sweep) and the normalised score 100 (R - R_random) / (R_oracle - R_random), where
R_random is the mean return of a uniformly random skill (estimated on the same sweep). The gap
R_oracle - R_random is reported beside the scores: a small gap means collapsed skills and makes
normalised scores meaningless.

Every env here resets to one start state and the policy is deterministic, so a skill's
trajectory is a function of z alone: ``TrajectoryCache`` rolls each skill out once and serves
every task evaluated on the same library (the MuJoCo envs make rollouts the dominant cost).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

import torch

from trainer.agents.rollout import episode_returns, rollout_skills
from trainer.library.format import SkillLibrary
from trainer.library.sampling import sampling_config
from trainer.selection.default_metric import resolve_metric
from trainer.selection.matching import Matching, select_for_task
from trainer.selection.methods import METHODS, get_method
from trainer.selection.metrics import EPIC, IMAGINED, METRICS
from trainer.selection.search import select_cem

if TYPE_CHECKING:
    from trainer.spec import CompiledTask

log = logging.getLogger(__name__)

# IRM methods by their table names (irm_cem -> cem), from the registry of selection methods.
IRM = {m.eval_name: m.name for m in METHODS.values()}
# The other matching metrics (the paper's L1/L2 ablations, the imagined return), each searched
# with CEM; the table names them by the metric.
OTHER_METRICS = {m: m for m in METRICS if m != EPIC}
# Baselines: the grid sweep, Env Rollout and Env CEM roll skills out; Random picks one blind.
BASELINES = ("grid", "env_rollout", "env_cem", "random")
# The library's recommended selector: CEM on the metric its manifest recommends
# (trainer.selection.default_metric), EPIC where it recommends none or its model is not trusted.
DEFAULT = "default"
_IRM_DEFAULT = tuple(m.eval_name for m in METHODS.values() if m.in_default_eval)
# The order of the table (kept as it was before the registry: default IRM rows first).
ALL_METHODS = (
    *_IRM_DEFAULT,
    *BASELINES,
    *OTHER_METRICS,
    *(name for name in IRM if name not in _IRM_DEFAULT),
    "relabel",
    DEFAULT,
)
DEFAULT_METHODS = (*_IRM_DEFAULT, *BASELINES, "l1", "l2", DEFAULT)


@dataclass(frozen=True)
class EvalBudget:
    oracle_skills: int = 2000  # dense sweep for the oracle and R_random
    spearman_skills: int = 500
    env_rollout_skills: int = 10
    env_cem_iterations: int = 3
    env_cem_samples: int = 50
    env_cem_elites: int = 10
    gd_steps: int = 500
    # Waypoint tasks (trainer.evaluation.long_horizon): the random floor's sequences, the oracle's
    # candidates per segment, the HRL manager's training episodes.
    random_sequences: int = 20
    oracle_per_segment: int = 20
    hrl_episodes: int = 40

    @classmethod
    def for_env(cls, env: str) -> EvalBudget:
        """Defaults sized to what one rollout costs: the env's ``EnvSpec.eval_budget`` overrides."""
        from trainer.envs import ENV_SPECS

        spec = ENV_SPECS.get(env)
        return cls(**spec.eval_budget) if spec is not None else cls()


class TrajectoryCache:
    """Discriminator-space trajectories (T + 1, disc_dim) of skills held for the whole horizon."""

    def __init__(self, library: SkillLibrary) -> None:
        self.library = library
        self.horizon = library.env.horizon
        self._store: dict[bytes, torch.Tensor] = {}
        self.rollouts = 0  # skills actually rolled out (the cache's misses)

    def __call__(self, z: torch.Tensor) -> torch.Tensor:
        z = z.detach().to(torch.float32).contiguous()
        keys = [row.numpy().tobytes() for row in z]
        missing = [i for i, k in enumerate(keys) if k not in self._store]
        if missing:
            lib = self.library
            states = lib.env.disc_state(
                rollout_skills(lib.actor, lib.env, z[missing], self.horizon)
            )
            for i, traj in zip(missing, states, strict=True):
                self._store[keys[i]] = traj
            self.rollouts += len(missing)
        return torch.stack([self._store[k] for k in keys])


def relabel_pick(library: SkillLibrary, reward: Any) -> torch.Tensor:
    """The Relabel baseline: the skill whose stored pretraining transitions earn the most task reward.

    Pretraining transitions (kept with the library) are relabelled with the task reward, grouped
    by the skill that produced them, and the skill with the highest mean reward per step wins.
    No new env steps; it only sees what pretraining happened to visit.
    """
    rp = library.replay
    if not rp:
        raise ValueError("relabel needs pretraining transitions; this library stores none")
    with torch.no_grad():
        r = reward(rp["s"], rp["s_next"]).double()
    skills, group = torch.unique(rp["z"], dim=0, return_inverse=True)
    total = torch.zeros(len(skills), dtype=torch.float64).index_add_(0, group, r)
    count = torch.zeros(len(skills), dtype=torch.float64).index_add_(0, group, torch.ones_like(r))
    return skills[int(torch.argmax(total / count))][None]


def _mean_se(xs: Sequence[float]) -> tuple[float, float]:
    n = len(xs)
    mean = sum(xs) / n
    if n < 2:
        return mean, 0.0
    var = sum((x - mean) ** 2 for x in xs) / (n - 1)
    return mean, math.sqrt(var / n)


def spearman(a: torch.Tensor, b: torch.Tensor) -> float:
    """Spearman rank correlation (average ranks for ties)."""

    def rank(x: torch.Tensor) -> torch.Tensor:
        x = x.double()
        order = torch.argsort(x)
        r = torch.empty_like(x)
        r[order] = torch.arange(len(x), dtype=torch.float64)
        # average ties
        uniq, inv = torch.unique(x, return_inverse=True)
        if len(uniq) < len(x):
            sums = torch.zeros(len(uniq), dtype=torch.float64).index_add_(0, inv, r)
            counts = torch.zeros(len(uniq), dtype=torch.float64).index_add_(
                0, inv, torch.ones_like(r)
            )
            r = (sums / counts)[inv]
        return r

    ra, rb = rank(a), rank(b)
    ra, rb = ra - ra.mean(), rb - rb.mean()
    denom = float(ra.norm() * rb.norm())
    return float((ra * rb).sum()) / denom if denom > 0 else 0.0


class ReturnOracle:
    """Episode returns of skills held for the whole horizon, batched (rollouts cached)."""

    def __init__(
        self, library: SkillLibrary, task: CompiledTask, cache: TrajectoryCache | None = None
    ) -> None:
        if task.is_sequence:
            raise ValueError("the zero-shot harness evaluates single-reward tasks")
        self.library = library
        self.reward = task.segments[0].reward
        self.horizon = library.env.horizon
        self.cache = cache or TrajectoryCache(library)

    def __call__(self, z: torch.Tensor) -> torch.Tensor:
        return episode_returns(self.cache(z), [self.reward], [self.horizon])


def evaluate_task(
    library: SkillLibrary,
    task: CompiledTask,
    methods: Sequence[str] = DEFAULT_METHODS,
    seeds: int = 3,
    sampling: dict[str, Any] | None = None,
    budget: EvalBudget | None = None,
    progress: Callable[[str], None] | None = None,
    cache: TrajectoryCache | None = None,
) -> dict[str, Any]:
    """Evaluate ``methods`` on one task; pass one ``cache`` to share rollouts across tasks."""
    unknown = [m for m in methods if m not in ALL_METHODS]
    if unknown:
        raise ValueError(f"unknown methods {unknown}; valid: {', '.join(ALL_METHODS)}")
    t0 = time.perf_counter()
    budget = budget or EvalBudget.for_env(library.env.name)
    d = library.skill_dim
    low, high = library.support
    returns_of = ReturnOracle(library, task, cache)
    horizon = library.env.horizon
    gen = torch.Generator().manual_seed(12345)  # the sweep is the same for every method
    sweep = low + (high - low) * torch.rand(budget.oracle_skills, d, generator=gen)
    sweep_returns = returns_of(sweep)
    r_oracle = float(sweep_returns.max())
    r_random = float(sweep_returns.mean())

    per_method: dict[str, dict[str, Any]] = {}
    matchings = [
        Matching.build(library, sampling_config(library, sampling, seed=s)) for s in range(seeds)
    ]
    default = resolve_metric(library.manifest)
    for m in methods:
        rets: list[float] = []
        skills: list[list[float]] = []
        env_steps = 0
        for s, matching in enumerate(matchings):
            if m in IRM or m in OTHER_METRICS or m == DEFAULT:
                method = IRM.get(m, "cem")
                metric = default.metric if m == DEFAULT else OTHER_METRICS.get(m, EPIC)
                extra = {k: getattr(budget, f) for k, f in get_method(method).eval_budget}
                z = torch.tensor(
                    [
                        select_for_task(matching, task, method, seed=s, metric=metric, **extra)
                        .segments[0]
                        .skill
                    ]
                )
                steps = 0
            elif m == "grid":
                cands = torch.linspace(0, 1, 10)[:, None] * (high - low) + low
                z, steps = cands[int(returns_of(cands).argmax())][None], 10 * horizon
            elif m == "env_rollout":
                g = torch.Generator().manual_seed(1000 + s)
                cands = low + (high - low) * torch.rand(budget.env_rollout_skills, d, generator=g)
                z = cands[int(returns_of(cands).argmax())][None]
                steps = budget.env_rollout_skills * horizon
            elif m == "env_cem":
                res = select_cem(
                    lambda zz: -returns_of(zz),
                    d,
                    low,
                    high,
                    seed=2000 + s,
                    iterations=budget.env_cem_iterations,
                    samples=budget.env_cem_samples,
                    elites=budget.env_cem_elites,
                )
                z, steps = torch.tensor([res.skill]), res.candidates_scored * horizon
            elif m == "random":
                g = torch.Generator().manual_seed(3000 + s)
                z, steps = low + (high - low) * torch.rand(1, d, generator=g), 0
            elif m == "relabel":
                z, steps = relabel_pick(library, returns_of.reward), 0
            else:  # pragma: no cover - guarded above
                raise AssertionError(m)
            rets.append(float(returns_of(z)[0]))
            skills.append([round(float(x), 5) for x in z[0]])
            env_steps = max(env_steps, steps)
        mean, se = _mean_se(rets)
        per_method[m] = {
            "return_mean": mean,
            "return_se": se,
            "env_steps": env_steps,
            "returns": rets,
            "skills": skills,
        }
        if progress:
            progress(m)
        log.info("%s: return %.1f ± %.1f", m, mean, se)

    # The oracle is the best return seen anywhere: the dense sweep or any method's pick.
    r_oracle = max([r_oracle] + [r for v in per_method.values() for r in v["returns"]])
    gap = r_oracle - r_random
    for v in per_method.values():
        norm = [100.0 * (r - r_random) / gap if gap > 0 else float("nan") for r in v["returns"]]
        v["normalized"], v["normalized_se"] = _mean_se(norm)

    # Rank agreement between EPIC loss and return over random skills (seed-0 context): the first
    # skills of the sweep, whose returns are already known (at most the whole sweep).
    probe = sweep[: budget.spearman_skills]
    with torch.no_grad():
        losses = matchings[0].loss_fn(task.segments[0].reward)(probe)
    rho_s = spearman(losses, returns_of(probe))
    # The same for the imagined return, where the library has a model (higher = better).
    rho_imagined: float | None = None
    if library.has_model:
        imagined = -matchings[0].loss_fn(task.segments[0].reward, IMAGINED, horizon)(probe)
        rho_imagined = spearman(imagined, returns_of(probe))
    return {
        "methods": per_method,
        "oracle": {"return": r_oracle, "skills_swept": budget.oracle_skills},
        "random_return": r_random,
        "gap": gap,
        "spearman": rho_s,
        "spearman_imagined": rho_imagined,
        "default_metric": default.to_dict(),
        "spearman_skills": len(probe),
        "seeds": seeds,
        "sampling": matchings[0].sampling.to_dict(),
        "library": library.digest,
        "budget": asdict(budget),
        "elapsed_s": round(time.perf_counter() - t0, 2),
    }
