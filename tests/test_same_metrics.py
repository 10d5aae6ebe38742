"""Same seed, same metrics: a tiny seeded Coin-gatherer run and a tiny Maze-bot run give the
per-iteration metrics (``metrics.csv`` without its wall-clock column) and the added skill's
sequence stored in ``tests/same_metrics.json``.

The fixture was written by this module's ``main`` (``python tests/test_same_metrics.py``) on the
commit before the core was laid out in subpackages, so a move of code that changes what a run
computes fails here. Rewrite it only for a change that is meant to change the numbers, and say
so in the commit. The ``added_skill_share`` column (issue 32's adoption metrics) was inserted
later into the stored rows, after a run of this checkout gave every stored column unchanged.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = Path(__file__).resolve().parent / "same_metrics.json"

#: a budget of a few seconds per run that still detects, trains and integrates a skill
TINY = ["iterations=3", "budget.steps_per_iteration=300", "adapter.num_envs=6",
        "adapter.horizon=25", "decision_rule.kind=manual", "decision_rule.iterations=[1]",
        "detector.min_count=3", "detector.min_f_score=1.0", "skill_training.iterations=1",
        "skill_training.steps_per_iteration=200", "skill_training.num_envs=4",
        # the skill factory's update before results/learned_skill_check/ made the fast one its
        # default: the fixture was written with it
        "skill_training.fisher=autograd", "skill_training.fvp_sub_sampling=1",
        "skill_training.critic_fit=minibatch"]


def tiny_run(example: str, out: Path) -> dict:
    """``asa run examples/EXAMPLE.yaml --set TINY``; its metrics rows (as written, without
    ``wall_time``) and the sequences of the skills it added."""
    from asa_plugin.cli import main

    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        status = main(["run", str(ROOT / "examples" / f"{example}.yaml"), "--out", str(out),
                       "--quiet", "--set", *TINY])
    assert status == 0, f"asa run {example}.yaml exited with {status}"
    with open(out / "metrics.csv", newline="") as f:
        rows = [{k: v for k, v in row.items() if k != "wall_time"} for row in csv.DictReader(f)]
    added = [event["skills"] for event in map(json.loads, (out / "events.jsonl").open())
             if event["event"] == "skill_added"]
    return {"metrics": rows, "added": added}


def _numbers(rows: list[dict]) -> list[dict]:
    return [{k: float(v) for k, v in row.items()} for row in rows]


@pytest.mark.slow  # trains two tiny runs, ~10 s
@pytest.mark.parametrize("example", ["coin_gatherer", "maze_bot"])
def test_a_tiny_seeded_run_gives_the_stored_metrics(example, tmp_path):
    if example == "maze_bot":
        pytest.importorskip("mujoco")
    stored = json.loads(FIXTURE.read_text())[example]
    got = tiny_run(example, tmp_path / example)
    assert got["added"] == stored["added"] and len(stored["added"]) == 1
    assert list(got["metrics"][0]) == list(stored["metrics"][0])  # the same columns
    assert len(got["metrics"]) == len(stored["metrics"])
    for i, (a, b) in enumerate(zip(_numbers(got["metrics"]), _numbers(stored["metrics"]))):
        assert a == pytest.approx(b, rel=1e-6, nan_ok=True), f"{example} iteration {i}"


def main() -> None:
    """Write the fixture from this checkout (one torch thread, as ``tests/conftest.py``)."""
    import tempfile

    import torch

    from asa_plugin.storage.files import atomic_write_text

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        stored = {example: tiny_run(example, Path(tmp) / example)
                  for example in ("coin_gatherer", "maze_bot")}
    atomic_write_text(FIXTURE, json.dumps(stored, indent=1) + "\n")
    print(f"wrote {FIXTURE.name}", file=sys.stderr)


if __name__ == "__main__":
    main()
