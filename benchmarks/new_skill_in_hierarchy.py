"""How an added skill behaves inside the hierarchy of a finished run.

Loads the run's last checkpoint (its adapter, with the added skills), trains one more iteration
on a copy (nothing is written to the run) and reports, for every added skill, how often the high
level chose it in that iteration's batch, its executions' median length, the share cut off
at the skill cap (the stop function never fired) and its share of the batch's low-level steps
(what makes a run slower once the skill is in: sampling time follows the low-level steps).

    python benchmarks/new_skill_in_hierarchy.py RUN_DIR [RUN_DIR ...]

Pass run folders that still hold their checkpoint, as ``asa run`` / ``asa experiment`` wrote
them (``runs/experiments/NAME/runs/CONDITION/seedS``); ``results/`` keeps none.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import yaml

from asa_plugin.plugins.registry import get_registry
from asa_plugin.spec.models import load_spec


def added_skill_use(run_dir: Path) -> list[dict]:
    """One row per added skill of the run at ``run_dir``: uses, median length, share at cap,
    share of the batch's low-level steps."""
    spec, _ = load_spec(run_dir / "spec.yaml")
    registry = get_registry()
    suite = registry.build("env", spec.env)
    adapter_spec = spec.adapter
    if getattr(adapter_spec, "tensorboard_log", None) is not None:  # write nothing to the run
        adapter_spec = adapter_spec.model_copy(update={"tensorboard_log": None})
    adapter = registry.build("adapter", adapter_spec, suite=suite, seed=spec.seed,
                             steps_per_iteration=spec.budget.steps_per_iteration)
    adapter.load(run_dir / "checkpoint" / "adapter")
    n_base = len(suite.skills())
    adapter.train_iteration()
    batch = adapter.collect_batch()
    steps = [s for t in batch.trajectories for s in t.steps]
    cap = adapter.skill_cap
    return skill_use_rows(steps, n_base, adapter.n_skills, cap)


def skill_use_rows(steps: list, first: int, n_skills: int, cap: int) -> list[dict]:
    """The rows of :func:`added_skill_use` for skills ``first .. n_skills - 1`` of ``steps``
    (high-level steps with ``skill`` and ``low_level_steps``)."""
    total = sum(s.low_level_steps for s in steps)
    rows = []
    for index in range(first, n_skills):
        lengths = np.array([s.low_level_steps for s in steps if s.skill == index])
        rows.append({
            "skill": index, "uses": int(lengths.size), "decisions": len(steps),
            "median_length": float(np.median(lengths)) if lengths.size else float("nan"),
            "share_at_cap": float(np.mean(lengths >= cap)) if lengths.size else float("nan"),
            "cap": cap,
            "low_level_share": float(lengths.sum() / total) if total else float("nan"),
        })
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    args = parser.parse_args()
    for run_dir in args.runs:
        if not (run_dir / "checkpoint" / "adapter").is_dir():
            raise SystemExit(f"{run_dir}: no checkpoint/adapter folder; pass a run folder "
                             "written by asa run / asa experiment")
        name = yaml.safe_load((run_dir / "spec.yaml").read_text()).get("name", run_dir.name)
        for row in added_skill_use(run_dir):
            print(f"{run_dir} ({name}): skill {row['skill']} chosen {row['uses']} of "
                  f"{row['decisions']} decisions, median {row['median_length']:.0f} low-level "
                  f"steps, {100 * row['share_at_cap']:.1f}% cut off at the cap "
                  f"({row['cap']}), {100 * row['low_level_share']:.1f}% of the batch's "
                  "low-level steps")


if __name__ == "__main__":
    main()
