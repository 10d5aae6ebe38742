"""Hook specifications of asa-plugin (the plugin contract).

A plugin is any module or object with functions marked ``@asa_plugin.plugins.hookspecs.hookimpl``.
Third-party distributions expose one through the ``asa_plugin`` entry-point group::

    [project.entry-points.asa_plugin]
    my_strategies = "my_package.plugin"

Registration hooks receive a ``register`` callback supplied by the host; the plugin calls it
once per strategy::

    @hookimpl
    def asa_register_detectors(register):
        register("my_detector", MyDetector, params=MyDetectorParams, description="...")

``register(name, factory, params=None, description="")``:

* ``name`` is the ``kind`` users write in YAML (envs use their gymnasium id);
* ``factory`` builds the strategy from the validated parameters (see ``docs/architecture.md``
  for the call of each role): the callable itself, or its import path ``"module:attr"``, which
  the registry imports only when a run first builds the strategy (so listing plugins and
  validating specs import no heavy library; keep ``params`` in a light module then);
* ``params`` is a pydantic model (``extra="forbid"``) of the parameters without ``kind``, or
  ``None`` when the strategy takes none.

Lifecycle hooks are called by the ``asa run`` loop; their return values are ignored.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pluggy

PROJECT_NAME = "asa_plugin"

hookspec = pluggy.HookspecMarker(PROJECT_NAME)
hookimpl = pluggy.HookimplMarker(PROJECT_NAME)

#: ``register(name, factory, params=None, description="")``; ``factory`` is a callable or a
#: ``"module:attr"`` import path
RegisterCallback = Callable[..., None]


# ---- registration hooks: one per role -----------------------------------------------------


@hookspec
def asa_register_detectors(register: RegisterCallback) -> None:
    """Register detectors: ``factory(**params)`` -> object with ``detect(batch)``."""


@hookspec
def asa_register_decision_rules(register: RegisterCallback) -> None:
    """Register decision rules: ``factory(**params)`` -> object with ``decide(...)``."""


@hookspec
def asa_register_rewards(register: RegisterCallback) -> None:
    """Register skill-training rewards: ``factory(**params)`` -> ``SkillReward``."""


@hookspec
def asa_register_stop_functions(register: RegisterCallback) -> None:
    """Register stop functions: ``factory(context=StopFunctionContext, **params)``."""


@hookspec
def asa_register_integrators(register: RegisterCallback) -> None:
    """Register integrators: ``factory(**params)`` -> ``Integrator``."""


@hookspec
def asa_register_skill_factories(register: RegisterCallback) -> None:
    """Register skill factories: ``factory(**params)`` -> ``SkillFactory``."""


@hookspec
def asa_register_adapters(register: RegisterCallback) -> None:
    """Register HRL adapters: ``factory(suite=EnvSuite, seed=int, steps_per_iteration=int,
    **params)`` -> ``HRLAdapter``."""


@hookspec
def asa_register_envs(register: RegisterCallback) -> None:
    """Register env suites under their gymnasium id: ``factory(**params)`` -> ``EnvSuite``."""


# ---- lifecycle hooks: called by the ASA loop ----------------------------------------------


@hookspec
def asa_candidate_found(iteration: int, candidates: list[Any]) -> None:
    """The detector returned ``candidates`` (``list[Candidate]``, best first) at ``iteration``."""


@hookspec
def asa_skill_trained(iteration: int, trained: Any) -> None:
    """A new skill finished training (``trained`` is a ``TrainedSkill``)."""


@hookspec
def asa_skill_integrated(iteration: int, skill_index: int, candidate: Any) -> None:
    """The skill at high-level action ``skill_index`` was added (``candidate`` may be None)."""


@hookspec
def asa_iteration_end(iteration: int, metrics: dict[str, Any]) -> None:
    """An ASA iteration ended with ``metrics`` (what is logged for that iteration)."""


#: role -> name of its registration hook
REGISTRATION_HOOKS: dict[str, str] = {
    "detector": "asa_register_detectors",
    "decision_rule": "asa_register_decision_rules",
    "reward": "asa_register_rewards",
    "stop_function": "asa_register_stop_functions",
    "integrator": "asa_register_integrators",
    "skill_factory": "asa_register_skill_factories",
    "adapter": "asa_register_adapters",
    "env": "asa_register_envs",
}

ROLES: tuple[str, ...] = tuple(REGISTRATION_HOOKS)
