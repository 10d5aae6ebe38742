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

``register(name, factory, params=None, description="", **options)``:

* ``name`` is the ``kind`` users write in YAML (envs use their gymnasium id);
* ``factory`` builds the strategy from the validated parameters (see ``docs/architecture.md``
  for the call of each role): the callable itself, or its import path ``"module:attr"``, which
  the registry imports only when a run first builds the strategy (so listing plugins and
  validating specs import no heavy library; keep ``params`` in a light module then);
* ``params`` is a pydantic model (``extra="forbid"``) of the parameters without ``kind``, or
  ``None`` when the strategy takes none;
* ``options`` are the role's registration options (:attr:`Role.options`): an env suite may
  name the adapter a spec without ``adapter.kind`` uses, ``default_adapter="options"``.

One registration hook per role of :data:`asa_plugin.plugins.roles.ROLE_TABLE`, made from it
below (``asa_register_detectors``, ..., ``asa_register_envs``).

Lifecycle hooks are called by the ``asa run`` loop; their return values are ignored.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pluggy

from asa_plugin.plugins.roles import ROLE_TABLE, Role, registration_hooks

PROJECT_NAME = "asa_plugin"

hookspec = pluggy.HookspecMarker(PROJECT_NAME)
hookimpl = pluggy.HookimplMarker(PROJECT_NAME)

#: ``register(name, factory, params=None, description="", **options)``; ``factory`` is a callable or a
#: ``"module:attr"`` import path
RegisterCallback = Callable[..., None]


# ---- registration hooks: one per role of the role table ----------------------------------


def _registration_hook(role: Role) -> Callable[[RegisterCallback], None]:
    """The hookspec ``asa_register_<role>s(register)`` of one role."""

    def spec(register: RegisterCallback) -> None:
        pass

    spec.__name__ = spec.__qualname__ = role.hook
    spec.__module__ = __name__
    extra = ", " + ", ".join(f"{name}=None" for name in role.options) if role.options else ""
    spec.__doc__ = (f"Register {role.plural}: ``register(name, factory, params=None, "
                    f"description=''{extra})``; the host calls ``{role.call}`` -> "
                    f"``{role.contract}``.")
    return hookspec(spec)


for _role in ROLE_TABLE:
    globals()[_role.hook] = _registration_hook(_role)
del _role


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


#: role -> name of its registration hook (from :data:`~asa_plugin.plugins.roles.ROLE_TABLE`)
REGISTRATION_HOOKS: dict[str, str] = registration_hooks()

ROLES: tuple[str, ...] = tuple(REGISTRATION_HOOKS)
