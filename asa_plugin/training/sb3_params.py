"""Parameters of the ``sb3`` skill factory :mod:`asa_plugin.training.sb3` (with torch and SB3),
which re-exports :class:`SB3SkillFactoryParams`; this module imports only pydantic
(:class:`~asa_plugin.spec.types.ParamsBase` says why)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from asa_plugin.spec.types import AlgorithmName, LayerSizes, TrpoUpdateParams


class SB3SkillFactoryParams(TrpoUpdateParams):
    """Parameters of the ``sb3`` skill factory (defaults: the paper's budget)."""

    algorithm: AlgorithmName = Field(
        "trpo", description="policy optimiser: sb3-contrib TRPO (paper) or SB3 PPO"
    )
    net_arch: LayerSizes = Field(
        default_factory=lambda: [64, 64],
        description="hidden layer sizes of the policy and value MLPs",
    )
    iterations: int = Field(300, ge=1, description="number of policy updates")
    steps_per_iteration: int = Field(
        20000, ge=1, description="low-level steps sampled per update (over all envs)"
    )
    horizon: int = Field(800, ge=1, description="skill-training episodes are cut after this")
    num_envs: int = Field(16, ge=1, description="parallel copies of the task in the batch")
    gamma: float = Field(0.99, gt=0, le=1, description="discount factor")
    learning_rate: float = Field(
        3e-4, gt=0, description="Adam step size (TRPO: value function only; PPO: both)"
    )
    deterministic: bool = Field(
        True, description="the trained skill acts with the policy's mode instead of sampling"
    )
    n_minibatches: int = Field(
        8, ge=1, description="minibatches per epoch of the value (TRPO) / PPO updates"
    )
    early_stop_success_rate: float | None = Field(
        None,
        gt=0,
        le=1,
        description="stop training once the success rate of the training episodes stayed at or "
        "above this for early_stop_patience iterations (None: always use the whole budget)",
    )
    early_stop_patience: int = Field(
        10, ge=1, description="iterations the success rate must stay above the early-stop level"
    )
    early_stop_plateau: int | None = Field(
        None,
        ge=1,
        description="stop training once the success rate of the training episodes has not "
        "risen above its best so far by more than early_stop_min_delta for this many "
        "iterations (a plateau; None: off). The iteration and reason are logged with the skill",
    )
    early_stop_min_delta: float = Field(
        0.01, ge=0, le=1, description="improvement of the success rate that ends a plateau"
    )
    keep_best: bool = Field(
        False,
        description="if the last iteration's success rate is below the best one seen, end with "
        "the policy that sampled that best iteration (latest of ties) instead of the last one; "
        "guards a warm-started policy against drifting away under RL",
    )
    time_feature: bool = Field(
        False,
        description="give the policy the share of its training horizon taken so far "
        "(steps / horizon) as an extra input, during training and when the skill runs; lets "
        "a policy on partial observations (LIDAR) time an open-loop motion",
    )
    compiled_run: bool = Field(
        True,
        description="let the trained skill run each execution to its end in one compiled call "
        "where the env offers it (Coin-gatherer; the same transitions as ticking it, up to "
        "float32 near-ties of two logits; measured 8-12x the ticked low-level steps/s in the "
        "sampler, benchmarks/bench_learned_skill.py); false: ticked every step, as every run "
        "before this option, whose samples it reproduces (a compiled skill's copies are "
        "decided again at once, so the no-wait sampler's later episodes start in another "
        "order)",
    )
    warm_start: Literal["none", "replay"] = Field(
        "none",
        description="'replay': before RL, fit the policy by maximum likelihood to the candidate's "
        "own skill sequence replayed from its start states (needs an adapter that exposes its "
        "skills); 'none': RL from a random policy, as in the paper",
    )
    warm_start_epochs: int = Field(
        1000, ge=1, description="passes over the replayed demonstrations (warm_start: replay)"
    )
    warm_start_learning_rate: float = Field(
        3e-3, gt=0, description="Adam step size of the demonstration fit (warm_start: replay)"
    )
    torch_threads: int = Field(
        1,
        ge=0,
        description="torch intra-op threads while training (restored afterwards); 1 is fastest "
        "for small MLPs and avoids oversubscription when runs share cores; 0 leaves it as is",
    )
