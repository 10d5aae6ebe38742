"""Parameters of the ``option_critic`` adapter :mod:`asa_plugin.adapters.option_critic` (with
torch), which re-exports :class:`OptionCriticParams`; this module imports only pydantic
(:class:`~asa_plugin.spec.types.ParamsBase` says why)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from asa_plugin.spec.types import LayerSizes, ParamsBase


class OptionCriticParams(ParamsBase):
    """Parameters of the ``option_critic`` adapter (the high level; skills come from the suite)."""

    num_envs: int = Field(50, ge=1, description="Env copies sampled together.")
    horizon: int = Field(50, ge=1, description="High-level steps per episode (then truncated).")
    gamma: float = Field(0.99, gt=0.0, le=1.0, description="Discount per high-level step.")
    gae_lambda: float = Field(
        0.95, ge=0.0, le=1.0, description="lambda of the lambda-returns / GAE over high-level steps."
    )
    n_steps: int = Field(
        10, ge=1, description="High-level steps per env copy between two A2C updates."
    )
    net_arch: LayerSizes = Field(
        default_factory=lambda: [32, 32],
        description="Hidden layer sizes of the shared torso (tanh) under the Q and pi heads.",
    )
    lr: float = Field(1e-3, gt=0.0, description="Adam step size.")
    max_grad_norm: float = Field(0.5, gt=0.0, description="Gradient-norm clipping per update.")
    option_policy: Literal["softmax", "epsilon_greedy"] = Field(
        "softmax",
        description="Policy over options: softmax of the pi head / temperature (actor-critic), "
        "or epsilon-greedy over Q (pi head unused for acting).",
    )
    temperature: float = Field(1.0, gt=0.0, description="softmax: pi = softmax(logits / T).")
    epsilon: float = Field(
        0.1, ge=0.0, le=1.0, description="epsilon_greedy: exploration rate at iteration 0."
    )
    epsilon_final: float | None = Field(
        None,
        ge=0.0,
        le=1.0,
        description="epsilon_greedy: rate reached after epsilon_decay_iterations (linear "
        "schedule); None keeps epsilon constant.",
    )
    epsilon_decay_iterations: int = Field(
        100, ge=1, description="epsilon_greedy: iterations of the linear epsilon schedule."
    )
    advantage: Literal["q_minus_v", "gae"] = Field(
        "q_minus_v",
        description="Advantage of the option-policy loss: Q(s,w) - V(s) (option-critic) or "
        "the GAE(lambda) advantage of the sampled returns.",
    )
    normalize_advantage: bool = Field(
        False,
        description="Standardise the advantages of each update (zero mean, unit std) before the "
        "option-policy loss, so the policy step no longer scales with the rewards (on Maze-bot "
        "it made the policy collapse: results/maze_bot_backward/README.md in commit f5dd1da).",
    )
    entropy_coef: float = Field(0.01, ge=0.0, description="Weight of the entropy bonus of pi.")
    value_coef: float = Field(0.5, ge=0.0, description="Weight of the critic loss on Q(s, w).")
    normalize_observations: bool = Field(
        True, description="Standardise observations with a running mean/std (clipped to +-10)."
    )
    option_durations: int | list[int] | None = Field(
        None,
        description="Fixed durations n_w (primitive steps) replacing the suite skills' stop "
        "functions: one int for all or one per suite skill; None keeps their own. Skills added "
        "by ASA keep their own stop function.",
    )
    skill_cap: int | None = Field(
        None, ge=1, description="Max primitive steps per skill execution; None: the suite's."
    )
    record_states: bool = Field(
        True, description="Record env states at every skill start/end (needed to train skills)."
    )
