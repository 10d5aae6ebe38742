"""The bundled example specs: all validate, and both environments' ASA specs share one method."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from asa_plugin.spec.models import load_spec

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
RUN_SPECS = sorted(p for p in EXAMPLES.glob("*.yaml")
                   if not p.stem.endswith(("experiment", "sweep"))
                   and not p.stem.startswith("reproduction_"))
REPRODUCTION = [EXAMPLES / "reproduction_coin_gatherer.yaml", EXAMPLES / "reproduction_maze_bot.yaml"]

#: the ASA method: every section but the env, the agent and the budgets
METHOD_SECTIONS = ("detector", "decision_rule", "reward", "skill_goal", "stop_function",
                   "integrator", "skill_training")
#: per-environment budget of the new skill (the paper gives them per environment)
SKILL_BUDGET = ("iterations", "steps_per_iteration", "horizon", "num_envs")


def method(path: Path) -> dict:
    raw = yaml.safe_load(path.read_text())
    out = {key: raw.get(key) for key in METHOD_SECTIONS}
    out["skill_training"] = {k: v for k, v in (out["skill_training"] or {}).items()
                             if k not in SKILL_BUDGET}
    return out


@pytest.mark.parametrize("path", RUN_SPECS, ids=lambda p: p.name)
def test_every_example_spec_validates(path):
    load_spec(path)


def test_one_asa_method_serves_both_environments():
    """The paper: one ASA configuration for both environments, "without the need of parameter
    change"; only budgets differ. The ASA specs carry the same method block."""
    coin, maze = method(EXAMPLES / "coin_gatherer.yaml"), method(EXAMPLES / "maze_bot.yaml")
    assert coin == maze
    for base in ("coin_gatherer_base.yaml", "maze_bot_base.yaml"):
        other = method(EXAMPLES / base)
        assert other["decision_rule"] == {"kind": "never"}
        assert {k: v for k, v in other.items() if k != "decision_rule"} == \
            {k: v for k, v in coin.items() if k != "decision_rule"}


def test_the_minigrid_specs_use_the_same_method():
    """The third-party environment's example carries the shared block too, and its base spec
    differs from it only in the decision rule."""
    coin = method(EXAMPLES / "coin_gatherer.yaml")
    assert method(EXAMPLES / "minigrid.yaml") == coin
    base = method(EXAMPLES / "minigrid_base.yaml")
    assert base.pop("decision_rule") == {"kind": "never"}
    assert base == {k: v for k, v in coin.items() if k != "decision_rule"}


def test_the_other_asa_specs_use_the_same_method():
    """The option-critic and HiPPO ASA specs carry maze_bot.yaml's method block (HiPPO with
    the warm start off: its latents cannot be replayed)."""
    maze = method(EXAMPLES / "maze_bot.yaml")
    assert method(EXAMPLES / "maze_bot_option_critic.yaml") == maze
    hippo = method(EXAMPLES / "maze_bot_hippo_asa.yaml")
    assert hippo["skill_training"].pop("warm_start") == "none"
    maze["skill_training"].pop("warm_start")
    assert hippo == maze


def _overrides(path: Path, condition: str) -> dict:
    (c,) = [c for c in yaml.safe_load(path.read_text())["conditions"] if c["name"] == condition]
    return c.get("overrides", {})


@pytest.mark.slow  # builds every condition, several seconds
def test_the_reproduction_grids_validate_and_share_their_methods():
    """Both pre-registered grids run the same three methods: the shared block, the original
    code's online method, and that method with the paper's null count; asa_paper_method differs
    from asa_original only in the null count."""
    from asa_plugin.cli import main

    for path in REPRODUCTION:
        assert main(["validate", str(path)]) == 0
    coin, maze = REPRODUCTION
    for name in ("asa_original", "asa_paper_method"):
        assert _overrides(coin, name) == _overrides(maze, name)
    original, paper = _overrides(coin, "asa_original"), _overrides(coin, "asa_paper_method")
    assert original["detector"] == {**paper["detector"], "null_model": "uniform",
                                    "drop_last_step": True}
    assert {k: v for k, v in original.items() if k != "detector"} == \
        {k: v for k, v in paper.items() if k != "detector"}
    assert original["decision_rule"]["deadline"] is None
    assert original["decision_rule"]["max_policy_entropy"] is None
    for path in REPRODUCTION:  # the shared block runs unchanged
        (asa,) = [c for c in yaml.safe_load(path.read_text())["conditions"] if c["name"] == "asa"]
        assert "overrides" not in asa
