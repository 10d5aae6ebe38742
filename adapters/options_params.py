"""Parameters of the ``options`` adapter :mod:`asa_plugin.adapters.options` (with torch and SB3),
which re-exports :class:`OptionsAdapterParams`; this module imports only pydantic
(:class:`~asa_plugin.spec.types.ParamsBase` says why)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from asa_plugin.spec.types import AlgorithmName, LayerSizes, TrpoUpdateParams


class OptionsAdapterParams(TrpoUpdateParams):
    """Parameters of the ``options`` adapter (the high level; skills come from the suite)."""

    algorithm: AlgorithmName = Field(
        "trpo", description="High-level learner: sb3-contrib TRPO (as in the paper) or SB3 PPO."
    )
    net_arch: LayerSizes = Field(
        default_factory=lambda: [32, 32],
        description="Hidden layer sizes of the policy and of the value network (separate nets).",
    )
    num_envs: int = Field(50, ge=1, description="Env copies sampled together.")
    horizon: int = Field(50, ge=1, description="High-level steps per episode (then truncated).")
    gamma: float = Field(0.99, gt=0.0, le=1.0, description="Discount per high-level step.")
    gae_lambda: float = Field(0.95, ge=0.0, le=1.0, description="GAE lambda of the advantage.")
    skill_cap: int | None = Field(
        None, ge=1, description="Max primitive steps per skill execution; None: the suite's."
    )
    learning_rate: float = Field(
        1e-3, gt=0.0, description="Adam step size (TRPO: value function only; PPO: both)."
    )
    batch_size: int | None = Field(
        None,
        ge=1,
        description="Minibatch size of the value (TRPO) or PPO updates; None: the largest "
        "divisor of the rollout size that is at most 256.",
    )
    n_critic_updates: int = Field(10, ge=1, description="TRPO: value-function epochs per update.")
    target_kl: float = Field(0.01, gt=0.0, description="TRPO: KL trust-region size.")
    cg_max_steps: int = Field(15, ge=1, description="TRPO: conjugate-gradient iterations.")
    critic_batch_size: int | None = Field(
        None,
        ge=1,
        description="TRPO, critic_fit adam: minibatch size of each Adam step; None: the whole "
        "batch.",
    )
    n_epochs: int = Field(10, ge=1, description="PPO: epochs per update.")
    clip_range: float = Field(0.2, gt=0.0, description="PPO: ratio clipping.")
    record_states: bool = Field(
        True, description="Record env states at every skill start/end (needed to train skills)."
    )
    sampler: Literal["no_wait", "lockstep"] = Field(
        "no_wait",
        description="no_wait: a copy whose skill stopped is decided again at once (the core "
        "sampler's collect); lockstep: SB3's own model.learn over the VecEnv, every copy "
        "waiting for the slowest skill of each step (the reference path; slower).",
    )
    compiled_skills: bool = Field(
        True,
        description="Let skills that can run to their end in one call (table walkers, fixed "
        "commands) do so; False ticks every skill (the reference path, same transitions).",
    )
    numpy_decide: bool = Field(
        True,
        description="no_wait sampler: evaluate the high-level policy in numpy for the "
        "decisions (the same distribution, skills drawn from the same torch generator; values "
        "and log-probs agree to float32 rounding, so runs part from the torch path's after a "
        "few updates; 0.23 vs 0.8 ms per call measured); False: SB3's torch forward.",
    )
    torch_threads: int | None = Field(
        1,
        ge=1,
        description="torch intra-op threads while the adapter samples and trains (small MLPs "
        "are fastest on one thread; more threads thrash on shared cores); None: torch's own.",
    )
    tensorboard_log: str | None = Field(
        None, description="Directory for SB3's TensorBoard logs of the high level; None: off."
    )
