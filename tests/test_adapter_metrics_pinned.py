"""Same seed, same metrics: the bundled adapters reproduce metrics recorded from earlier code.

Each case builds a bundled adapter on a bundled suite with a tiny budget and seed 0, trains one
iteration, adds a skill for the best candidate detected in that batch (``start_obs_avg``: the
head grows from the candidate's start features) and trains once more. The metrics of both
iterations, wall-clock ``time_*`` entries aside, and the high level's skill probabilities at
the candidate's first start observations after them must equal ``adapter_metrics_pinned.json``
(to one part in a million: a few float32 roundings, which another CPU's kernels may add;
tanh as ``2 sigmoid(2x) - 1`` in HiPPO's update already moves its loss by 9e-6),
written by the code before the adapters shared ``asa_plugin.adapter_kit`` and HiPPO became a
package. A change that alters what an adapter computes fails here; one that alters it on
purpose writes the file anew with ``python tests/test_adapter_metrics_pinned.py`` and says why.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

import pytest

FIXTURE = Path(__file__).resolve().parent / "adapter_metrics_pinned.json"


def coin_gatherer() -> Any:
    from asa_plugin.envs.coin_gatherer_suite import CoinGathererSuite

    return CoinGathererSuite(skill_cap=150)


def maze_bot() -> Any:
    from asa_plugin.envs.maze_bot_suite import MazeBotSuite

    return MazeBotSuite(skill_cap=20, skills=["forward", "turn_left"], penalty_per="decision",
                        discrete_actions=True)


#: case -> (adapter module and class, suite, steps_per_iteration, adapter params)
CASES: dict[str, tuple[str, Any, int, dict[str, Any]]] = {
    "options_coin_gatherer": ("asa_plugin.adapters.options:OptionsAdapter", coin_gatherer, 200,
                              {"num_envs": 10, "horizon": 10, "net_arch": [16, 16]}),
    "option_critic_coin_gatherer": ("asa_plugin.adapters.option_critic:OptionCriticAdapter",
                                    coin_gatherer, 200,
                                    {"num_envs": 10, "horizon": 10, "n_steps": 5,
                                     "net_arch": [16, 16]}),
    "option_critic_maze_bot": ("asa_plugin.adapters.option_critic:OptionCriticAdapter", maze_bot,
                               100, {"num_envs": 5, "horizon": 10, "n_steps": 5,
                                     "net_arch": [16, 16], "gamma": 0.9}),
    "hippo_coin_gatherer": ("asa_plugin.adapters.hippo:HippoAdapter", coin_gatherer, 40,
                            {"num_envs": 5, "horizon": 10, "latent_dim": 4, "period_min": 2,
                             "period_max": 5, "epochs": 2, "minibatches": 2,
                             "manager_net_arch": [16], "skill_net_arch": [16],
                             "value_net_arch": [16]}),
}


def run_case(name: str, adapter_class: Any = None) -> dict[str, Any]:
    """The case's two iterations' metrics and the probabilities after them
    (``adapter_class`` replaces the case's own class)."""
    from importlib import import_module

    from asa_plugin.contracts.protocols import TrainedSkill
    from asa_plugin.detection.candidates import detect
    from asa_plugin.integration.integrators import StartObsAvgIntegrator

    path, make_suite, steps, params = CASES[name]
    if adapter_class is None:
        module, attr = path.split(":")
        adapter_class = getattr(import_module(module), attr)
    suite = make_suite()
    adapter = adapter_class(suite=suite, seed=0, steps_per_iteration=steps, **params)
    rows = [adapter.train_iteration()]
    candidates = detect(adapter.collect_batch(), min_count=2, min_f_score=1.0)
    assert candidates, f"{name}: no candidate in the first batch to add a skill for"
    adapter.add_skill(TrainedSkill(skill=suite.skills()[0]), StartObsAvgIntegrator(),
                      candidates[0])
    rows.append(adapter.train_iteration())
    probabilities = adapter.action_probabilities(candidates[0].start_observations[:3])
    return {"metrics": [{k: float(v) for k, v in sorted(row.items()) if not k.startswith("time_")}
                        for row in rows],
            "probabilities": [[float(x) for x in row] for row in probabilities]}


def same(a: float, b: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return a == pytest.approx(b, rel=1e-6, abs=1e-9)


@pytest.mark.parametrize("name", sorted(CASES))
def test_a_seeded_tiny_run_gives_the_pinned_metrics(name):
    if "maze_bot" in name:
        pytest.importorskip("mujoco")
    expected = json.loads(FIXTURE.read_text())[name]
    got = run_case(name)
    assert [sorted(row) for row in got["metrics"]] == \
        [sorted(row) for row in expected["metrics"]], f"{name}: other metrics than the pinned ones"
    for i, (row, pinned) in enumerate(zip(got["metrics"], expected["metrics"])):
        changed = {k: (pinned[k], row[k]) for k in row if not same(row[k], pinned[k])}
        assert not changed, f"{name}, iteration {i}: (pinned, now) {changed}"
    probabilities = [x for row in got["probabilities"] for x in row]
    pinned = [x for row in expected["probabilities"] for x in row]
    assert len(probabilities) == len(pinned) and all(map(same, probabilities, pinned)), \
        f"{name}: skill probabilities (pinned, now) {expected['probabilities']}, " \
        f"{got['probabilities']}"


if __name__ == "__main__":  # write the fixture anew from the code as it is
    pinned = {name: run_case(name) for name in sorted(CASES)}
    FIXTURE.write_text(json.dumps(pinned, indent=1, sort_keys=True) + "\n")
    print(f"wrote {FIXTURE}", file=sys.stderr)
