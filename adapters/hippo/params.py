"""Parameters of the ``hippo`` adapter :mod:`asa_plugin.adapters.hippo.adapter` (with torch);
``asa_plugin.adapters.hippo`` and its ``adapter`` module re-export :class:`HippoParams`. This
module imports only pydantic (:class:`~asa_plugin.spec.types.ParamsBase` says why)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from asa_plugin.spec.types import LayerSizes, ParamsBase


class HippoParams(ParamsBase):
    """Parameters of the ``hippo`` adapter (YAML: ``adapter: {kind: hippo, <field>: ...}``).

    The adapter knows no environment by name: env-specific settings (the period range, the
    number of latents, ...) belong in the spec; the example YAMLs carry the original
    experiment's values for Coin-gatherer and Maze-bot. Fields left at ``None`` are resolved
    from the suite's protocol when the adapter is built: ``latent_dim`` from the size of its
    skill set, ``skill_cap`` from its ``skill_cap``.
    """

    latent_dim: int | None = Field(
        default=None,
        ge=1,
        description="Number of latent skills z. None: one more than the env suite's pre-trained "
        "skill set, i.e. as many skills as the ASA agent has after adding one (the paper's "
        "comparison; HiPPO's only structural choice).",
    )
    period_min: int = Field(
        default=5,
        ge=1,
        description="Shortest time commitment p (low-level steps). The default range 5..15 is "
        "centred on the HiPPO paper's fixed period of 10; set the env's own range in the spec "
        "(the example YAMLs use the original experiment's).",
    )
    period_max: int = Field(
        default=15,
        ge=1,
        description="Longest time commitment p; p ~ U{period_min..period_max} at every decision "
        "(HiPPO's randomised period makes skills robust to when they are stopped).",
    )
    num_envs: int = Field(
        default=16, ge=1, description="Parallel env copies (16: enough decisions per tick to "
        "amortise the batched forwards, small enough for 2 CPU cores)."
    )
    horizon: int = Field(
        default=50,
        ge=1,
        description="Manager decisions per episode (high-level horizon; 50 like the SMDP agents).",
    )
    low_level_steps_per_iteration: int | None = Field(
        default=None,
        ge=1,
        description="Primitive steps sampled per iteration. None: steps_per_iteration (high-level "
        "budget of the other agents) times the mean period (period_min + period_max) / 2.",
    )
    gamma: float = Field(
        default=0.99, gt=0.0, le=1.0,
        description="Discount per manager decision (reported avg_discounted_return, and the "
        "default training discount through low_level_gamma).",
    )
    low_level_gamma: float | None = Field(
        default=None, gt=0.0, le=1.0,
        description="Training discount per primitive step. None: gamma ** (1 / mean period), "
        "so the training horizon in decisions equals the reported one.",
    )
    gae_lambda: float = Field(default=0.95, ge=0.0, le=1.0, description="GAE lambda (PPO's).")
    clip_range: float = Field(
        default=0.1, gt=0.0,
        description="PPO clip epsilon for both ratios (0.1 as in the HiPPO paper: the manager and "
        "skill ratios move together, so a tighter clip than PPO's 0.2 keeps updates stable).",
    )
    epochs: int = Field(default=10, ge=1, description="PPO epochs per iteration (PPO default).")
    minibatches: int = Field(
        default=4, ge=1, description="Minibatches per epoch over the iteration's low-level steps "
        "(4: each minibatch still holds a few hundred decisions at default budgets)."
    )
    update_tanh: Literal["exact", "sigmoid"] = Field(
        default="exact",
        description="How the PPO update evaluates the networks' tanh. exact: torch.tanh (the "
        "committed results' arithmetic). sigmoid: 2 * sigmoid(2x) - 1, the same function up to "
        "float32 rounding (a few 1e-7), about half the CPU time of this CPU build's torch.tanh "
        "(benchmarks/bench_hippo_update.py); the samplers keep the exact tanh.",
    )
    value_inputs: Literal["all", "distinct"] = Field(
        default="all",
        description="Rows the update evaluates V on. all: every minibatch row (the committed "
        "results' arithmetic). distinct: V once per distinct value input of the iteration's "
        "batch, gathered per minibatch row (the same loss, repeated rows' gradients summed in "
        "another order); used only when the distinct inputs are at most half a minibatch "
        "(Coin-gatherer: ~1,500 distinct observations in 62,500 steps), else as all.",
    )
    learning_rate: float = Field(default=3e-4, gt=0.0, description="Adam step size (HiPPO's).")
    ent_coef_manager: float = Field(
        default=0.01, ge=0.0,
        description="Entropy bonus of the manager (keeps all latents in use while they differ "
        "little early on).",
    )
    ent_coef_skill: float = Field(
        default=0.0, ge=0.0, description="Entropy bonus of the skill network."
    )
    vf_coef: float = Field(default=0.5, ge=0.0, description="Value-loss weight (PPO default).")
    max_grad_norm: float = Field(default=0.5, gt=0.0, description="Gradient-norm clip.")
    normalize_advantage: bool = Field(
        default=True, description="Standardise the skill and manager advantages per batch."
    )
    latent_dependent_baseline: bool = Field(
        default=False,
        description="Use V(s, z, tau) (HiPPO's latent-dependent baseline) instead of V(s).",
    )
    skill_net_arch: LayerSizes = Field(
        default=[64, 64], description="Hidden layers of the skill network pi(a | s, z, tau)."
    )
    manager_net_arch: LayerSizes = Field(
        default=[32, 32], description="Hidden layers of the manager pi(z | s)."
    )
    value_net_arch: LayerSizes = Field(default=[64, 64], description="Hidden layers of V.")
    init_log_std: float = Field(
        default=0.0, description="Initial log standard deviation of continuous actions."
    )
    torch_threads: int | None = Field(
        default=1, ge=1,
        description="Torch intra-op threads while sampling/updating (restored afterwards); 1 "
        "because the networks are tiny and called once per tick. None: leave torch's setting.",
    )
    sampler: Literal["numpy", "torch"] = Field(
        default="numpy",
        description="Inference while sampling. numpy: float32 numpy copies of the manager and "
        "skill network (refreshed before every rollout, i.e. after every update), one batched "
        "forward per network per tick. torch: the same forwards through the torch modules "
        "(the reference path; slower). Both draw the same random numbers from the adapter's "
        "seeded generator and give the same latents and actions for the same seed.",
    )
    skill_cap: int | None = Field(
        default=None, ge=1,
        description="Low-level step cap of added (ASA) skills. None: the suite's skill_cap, "
        "else 150.",
    )

    @model_validator(mode="after")
    def _check_periods(self) -> HippoParams:
        if self.period_min > self.period_max:
            raise ValueError(
                f"period_min ({self.period_min}) must be <= period_max ({self.period_max}); "
                "swap them or set both"
            )
        return self
