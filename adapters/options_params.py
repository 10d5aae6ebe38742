"""Parameters of the ``options`` adapter :mod:`asa_plugin.adapters.options` (with torch and SB3),
which re-exports :class:`OptionsAdapterParams`; this module imports only pydantic
(:class:`~asa_plugin.spec.types.ParamsBase` says why)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from asa_plugin.spec.types import AlgorithmName, LayerSizes, ParamsBase


class OptionsAdapterParams(ParamsBase):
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
    fisher: Literal["autograd", "analytic"] = Field(
        "analytic",
        description="TRPO: Fisher-vector products of the conjugate gradient. analytic: the "
        "exact product J^T (diag p - p p^T) J v, one Jacobian-vector and one vector-Jacobian "
        "product of the logits (asa_plugin.training.trpo; the same step to float rounding, 2-4x faster "
        "per product at the paper's batch); autograd: sb3-contrib's double backward through the "
        "KL (the default before results/trpo_check/). With autograd, fvp_sub_sampling 1 and "
        "critic_fit minibatch, sb3-contrib's own class runs, bit for bit as before.",
    )
    fvp_sub_sampling: int = Field(
        5,
        ge=1,
        description="TRPO: the Fisher-vector products use every k-th sample of the batch (the "
        "gradient and the line search keep all of it); 1: every sample, as sb3-contrib. With 5, "
        "the policy step kept a cosine above 0.98 to sb3-contrib's on Coin-gatherer "
        "(benchmarks/bench_trpo_update.py).",
    )
    critic_fit: Literal["minibatch", "adam", "lbfgs"] = Field(
        "lbfgs",
        description="TRPO: how the value function is fitted per update. lbfgs: one L-BFGS fit "
        "of at most critic_steps iterations on the whole batch, as the original experiments "
        "fitted their baseline; minibatch: sb3-contrib's n_critic_updates epochs of batch_size "
        "minibatches, one Adam step each (the default before results/trpo_check/); adam: "
        "critic_steps Adam steps on the whole batch (or on critic_batch_size minibatches). The "
        "defaults (analytic, 5, lbfgs, 10) learn the Coin-gatherer base as well as sb3-contrib's "
        "update on 8 seeds (results/trpo_check/: 6 of 8 deliver either way, mean +0.19, p 0.63) "
        "in about a quarter of the time per run.",
    )
    critic_steps: int = Field(
        10, ge=1, description="TRPO, critic_fit adam / lbfgs: Adam steps or L-BFGS iterations."
    )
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
