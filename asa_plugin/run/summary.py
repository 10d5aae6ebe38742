"""What a run did, in a few plain lines: ``asa run`` prints this when the run ends.

:func:`summarize_run` reads a run folder (``spec.yaml``, ``metrics.csv``, ``events.jsonl``) and
says whether ASA added a skill (after which iteration, for which sequence, how well the new
skill learned, the return before and after it) or why it added none (the decision rule never
adds, the detector listed no candidate, the entropy guard held, the rule's iterations had no
candidate, ...), whether the high level collected any reward at all, and where to look
next. It only reads files, so it works on any run folder, finished, stopped or resumed, and a
damaged or missing file is reported in the summary instead of raising.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

from asa_plugin.run.adoption import DIP_HORIZON, FINAL_WINDOW, skills_adoption

#: iterations averaged for "the return at the end" and "the return before the skill"
WINDOW = 10

#: a bundled env's words for its reward, and the committed grid that shows how often a seed
#: collects none: (what the reward is, results folder, seeds without reward, seeds, first
#: rewarded iteration of the others (lowest, highest), iterations of those runs)
NO_REWARD_FACTS = {
    "asa/CoinGatherer-v0": ("delivered a coin", "results/coin_gatherer/", 2, 8, (1, 21), 300),
}


def no_reward_note(env: str, iterations: int) -> str:
    """Why a run's return can be 0 throughout, from the committed grid of its env if any."""
    if env not in NO_REWARD_FACTS:
        return "the high level collected no reward"
    what, where, none, seeds, (first, last), budget = NO_REWARD_FACTS[env]
    grid = (f"in {where}, {none} of {seeds} seeds never {what} in {budget} iterations, base "
            f"and ASA alike, and the others first did between iterations {first} and {last}")
    if iterations < budget // 3:
        return f"the high level has not {what} yet; {iterations} iterations are few ({grid})"
    return (f"the high level never {what}. At this budget that happens on about 1 seed in "
            f"{round(seeds / none)} ({grid}); another --seed most likely learns. Exact numbers "
            "differ between machines: floating-point differences make two runs of one seed "
            "part after a few iterations")


def _read_spec(run_dir: Path) -> tuple[dict[str, Any], str | None]:
    try:
        import yaml

        spec = yaml.safe_load((run_dir / "spec.yaml").read_text())
    except Exception as exc:  # noqa: BLE001  (a summary reports, it does not fail the run)
        return {}, f"spec.yaml could not be read ({type(exc).__name__}: {exc})"
    return (spec if isinstance(spec, dict) else {}), None


def _read_metrics(run_dir: Path) -> tuple[list[dict[str, float]], str | None]:
    path = run_dir / "metrics.csv"
    if not path.exists():
        return [], "metrics.csv is missing (the run logged no iteration)"
    rows = []
    try:
        with open(path, newline="") as f:
            for raw in csv.DictReader(f):
                row = {}
                for key, value in raw.items():
                    try:
                        row[key] = float(value)
                    except (TypeError, ValueError):
                        row[key] = math.nan
                rows.append(row)
    except (OSError, csv.Error) as exc:
        return rows, f"metrics.csv could not be read ({exc})"
    return rows, None


def _read_events(run_dir: Path) -> tuple[list[dict[str, Any]], str | None]:
    path = run_dir / "events.jsonl"
    if not path.exists():
        return [], None
    events, bad = [], 0
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        return [], f"events.jsonl could not be read ({exc})"
    for line in lines:
        try:
            event = json.loads(line)
        except ValueError:
            bad += 1
            continue
        if isinstance(event, dict):
            events.append(event)
    return events, (f"events.jsonl has {bad} line(s) that are not JSON" if bad else None)


def _mean(rows: list[dict[str, float]], key: str) -> float:
    values = [r.get(key, math.nan) for r in rows]
    values = [v for v in values if math.isfinite(v)]
    return sum(values) / len(values) if values else math.nan


def _num(value: float, digits: int = 3) -> str:
    return "n/a" if not math.isfinite(value) else f"{value:.{digits}f}"


def _sequence(event: dict[str, Any]) -> str:
    skills = event.get("skills")
    text = str(list(skills)) if isinstance(skills, list) else "?"
    names = event.get("skill_names")
    if isinstance(names, list) and names:
        text += f" ({', '.join(str(n) for n in names)})"
    return text


def adoption_line(numbers: dict[str, Any] | None) -> str | None:
    """The adoption of one added skill (:func:`asa_plugin.run.adoption.skills_adoption`) in
    words, or None where the run logged no shares."""
    if not numbers or numbers.get("final_share") is None:
        return None
    final, lag, dip = numbers["final_share"], numbers["adoption_lag"], numbers["dip"]
    text = (f"  Adoption: {_num(100 * final, 1)}% of the high level's decisions over the last "
            f"{FINAL_WINDOW} iterations; ")
    text += ("never reached half of that" if lag is None else
             f"half of that first reached {lag} iteration(s) after the decision")
    if dip is not None:
        text += (f"; the return dipped {_num(dip)} below its value at the decision within "
                 f"{DIP_HORIZON} iterations" if dip > 0 else
                 f"; the return did not fall below its value at the decision within "
                 f"{DIP_HORIZON} iterations")
    if numbers.get("retired_at") is not None:
        text += f"; retired after iteration {numbers['retired_at']} (unused)"
    return text + "."


def _skill_lines(event: dict[str, Any], rows: list[dict[str, float]],
                 adopted: dict[str, Any] | None = None) -> list[str]:
    """What one ``skill_added`` event says, the return before and after it, and how the high
    level took it up (``adopted``: its :func:`~asa_plugin.run.adoption.skills_adoption`)."""
    it = event.get("iteration")
    name = event.get("name", "?")
    if event.get("source") == "reference":
        lines = [(f"Reference skill {name!r} added after iteration {it} (a hand-made skill of "
                 "the env suite, not one ASA found).")]
    else:
        lines = [(f"Skill {name} added after iteration {it}, for the sequence {_sequence(event)}"
                 f" (count {event.get('count', '?')}, f-score "
                 f"{_num(float(event.get('f_score', math.nan)), 2)}).")]
        curve = event.get("curve") or []
        info = event.get("training_info") or {}
        last = curve[-1].get("success_rate", math.nan) if curve else math.nan
        parts = [(f"{len(curve)} training iterations in "
                 f"{float(event.get('training_seconds', math.nan)):.0f} s"),
                 f"success rate {_num(float(last))} in the last one"]
        if "restored_success_rate" in info:
            parts.append(f"kept its best iteration ({info.get('restored_iteration')}, success "
                         f"rate {_num(float(info['restored_success_rate']))})")
        if "replay_success_rate" in info:
            parts.append("the replayed sequence itself reached the goal in "
                         f"{float(info['replay_success_rate']):.0%} of its starts")
        if "early_stop" in info:
            parts.append(f"stopped early: {info['early_stop']}")
        lines.append("  Its training: " + "; ".join(parts) + ".")
    if isinstance(it, (int, float)):
        before = [r for r in rows if r.get("iteration", math.nan) <= it][-WINDOW:]
        after = [r for r in rows if r.get("iteration", math.nan) > it]
        if not after:
            lines.append("  No iteration ran with it yet.")
        else:
            tail = after[-WINDOW:]
            lines.append(
                f"  Return (avg_discounted_return): {_num(_mean(before, 'avg_discounted_return'))}"
                f" over the {len(before)} iteration(s) up to it, "
                f"{_num(_mean(tail, 'avg_discounted_return'))} over the last {len(tail)} of the "
                f"{len(after)} with it (the run against itself; ASA's gain is measured against a "
                "run without it: the same spec and seed with --set decision_rule.kind=never).")
            line = adoption_line(adopted)
            if line is not None:
                lines.append(line)
    return lines


def _why_nothing(spec: dict[str, Any], events: list[dict[str, Any]],
                 rows: list[dict[str, float]]) -> str:
    """Why no skill was added: the most specific reason the logs support."""
    rule = spec.get("decision_rule") or {}
    kind = rule.get("kind", "?")
    if kind == "never":
        return ("the decision rule is 'never' (a run without ASA: detection is logged, nothing "
                "is added)")
    listed = [e for e in events if e.get("event") == "candidates"]
    with_candidates = [e for e in listed if e.get("n_candidates", 0)]
    detector = spec.get("detector") or {}
    if not with_candidates:
        where = f" in any of the {len(listed)} iterations" if listed else ""
        return (f"the detector listed no candidate{where} (detector min_count "
                f"{detector.get('min_count', '?')}, min_f_score {detector.get('min_f_score', '?')}"
                "): no skill sequence was frequent enough against its null count")
    best = max(with_candidates, key=lambda e: e["top"][0].get("f_score", 0) if e.get("top") else 0)
    best_f = best["top"][0].get("f_score", math.nan) if best.get("top") else math.nan
    found = (f"the detector listed candidates in {len(with_candidates)} of {len(listed)} "
             f"iterations (best f-score {_num(float(best_f), 2)}, iteration "
             f"{best.get('iteration')})")
    if kind == "manual":
        wanted = [int(i) for i in rule.get("iterations") or []]
        have = {e.get("iteration") for e in with_candidates}
        return (f"{found}, but the manual rule adds only at iterations {wanted}, and "
                + ("none of them ran" if not any(i in {e.get('iteration') for e in listed}
                                                for i in wanted)
                   else "the detector listed no candidate there"
                   if not any(i in have for i in wanted)
                   else "the listed sequence was not among the candidates there"))
    if kind == "f_score_jump" and rule.get("max_policy_entropy") is not None:
        limit = float(rule["max_policy_entropy"])
        entropy = [(r.get("policy_entropy", math.nan), r.get("iteration")) for r in rows]
        finite = [(e, i) for e, i in entropy if math.isfinite(e)]
        if finite and all(e > limit for e, _ in finite):
            low, at = min(finite)
            return (f"{found}, but the entropy guard held in every iteration: policy_entropy "
                    f"stayed above the rule's max_policy_entropy {limit} (lowest "
                    f"{low:.3f}, iteration {int(at)}), so the high level was still choosing "
                    "almost at random and the rule did not decide")
    return (f"{found}, but none passed the decision rule {kind!r} "
            f"({', '.join(f'{k} {v}' for k, v in rule.items() if k != 'kind') or 'defaults'})")


def summarize_run(run_dir: str | Path) -> str:
    """A few plain lines on what the run in ``run_dir`` did (see the module docstring)."""
    run_dir = Path(run_dir)
    spec, spec_problem = _read_spec(run_dir)
    rows, rows_problem = _read_metrics(run_dir)
    events, events_problem = _read_events(run_dir)
    budget = (spec.get("budget") or {}).get("iterations", "?")
    env = (spec.get("env") or {}).get("kind", "?")
    lines = [(f"What happened in {run_dir} ({spec.get('name', '?')}, seed {spec.get('seed', '?')},"
             f" env {env}): {len(rows)} of {budget} iterations.")]
    lines += [f"  Note: {p}." for p in (spec_problem, rows_problem, events_problem) if p]
    if rows:
        tail = rows[-WINDOW:]
        lines.append(f"Return (avg_discounted_return): {_num(rows[0].get('avg_discounted_return', math.nan))}"
                     f" in the first iteration, {_num(_mean(tail, 'avg_discounted_return'))} "
                     f"over the last {len(tail)}.")
    added = [e for e in events if e.get("event") == "skill_added"]
    adopted = skills_adoption(events, rows)
    for event in added:
        lines += _skill_lines(event, rows, adopted.get(str(event.get("name"))))
    if not added:
        lines.append(f"No skill added: {_why_nothing(spec, events, rows)}.")
    returns = [r.get("avg_return", math.nan) for r in rows]
    if returns and all(math.isfinite(v) and v == 0 for v in returns):
        note = no_reward_note(env, len(rows))
        lines.append(f"The return was 0 in all {len(rows)} iterations, so curve.png is flat at 0: "
                     f"{note}.")
    lines.append(f"Where to look, in {run_dir}: events.jsonl (the candidates of every "
                 "iteration, the decision, an added skill with its training curve), metrics.csv "
                 "(one row per iteration), curve.png.")
    return "\n".join(lines)


#: where a run's wall time goes (``timings.json``, printed at the end of ``asa run``)
TIMING_PHASES = ("sampling", "learner_update", "adapter_other", "detection", "skill_training",
                 "checkpointing")


def format_timings(timings: dict[str, float]) -> str:
    """A small table of the phases' seconds and shares of their total."""
    total = sum(timings.values()) or 1.0
    lines = [f"{'phase':16s} {'seconds':>9s} {'share':>6s}"]
    for phase in TIMING_PHASES:
        if phase in timings:
            lines.append(f"{phase:16s} {timings[phase]:9.1f} {timings[phase] / total:6.1%}")
    lines.append(f"{'total':16s} {sum(timings.values()):9.1f}")
    return "\n".join(lines)
