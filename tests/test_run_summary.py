"""asa_plugin.run.summary: what a run did, from its folder (synthetic run folders, no training)."""

from __future__ import annotations

import csv
import json

import yaml

from asa_plugin.run.summary import summarize_run

FIELDS = ["iteration", "avg_discounted_return", "avg_return", "policy_entropy", "n_skills"]


def run_folder(tmp_path, *, iterations=20, returns=None, entropy=None, events=(), spec=None):
    """A run folder as ``asa run`` leaves it: spec.yaml, metrics.csv, events.jsonl."""
    base = {"name": "demo", "seed": 3, "env": {"kind": "me/Env-v0"},
            "budget": {"iterations": iterations, "steps_per_iteration": 100},
            "detector": {"kind": "trie", "min_count": 20, "min_f_score": 2.0},
            "decision_rule": {"kind": "f_score_jump", "factor": 1.5, "max_policy_entropy": 0.5}}
    for key, value in (spec or {}).items():
        base[key] = value
    (tmp_path / "spec.yaml").write_text(yaml.safe_dump(base))
    returns = returns if returns is not None else [float(i) for i in range(iterations)]
    entropy = entropy if entropy is not None else [0.9] * iterations
    with open(tmp_path / "metrics.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=FIELDS)
        writer.writeheader()
        for i in range(iterations):
            writer.writerow({"iteration": i, "avg_discounted_return": returns[i] / 2,
                             "avg_return": returns[i], "policy_entropy": entropy[i],
                             "n_skills": 4})
    (tmp_path / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
    return tmp_path


def candidates(iteration, f_score=None):
    top = [] if f_score is None else [{"skills": [1, 2], "count": 30, "null_count": 3.0,
                                       "f_score": f_score}]
    return {"event": "candidates", "iteration": iteration, "top": top, "n_candidates": len(top)}


ADDED = {"event": "skill_added", "iteration": 9, "name": "asa_1", "skill_index": 4,
         "source": "asa", "training_seconds": 12.4, "skills": [1, 2, 2], "count": 40,
         "null_count": 2.0, "f_score": 20.0, "skill_names": ["left", "up", "up"],
         "curve": [{"iteration": 0, "success_rate": 0.5}, {"iteration": 1, "success_rate": 0.75}],
         "training_info": {"replay_success_rate": 0.9, "restored_iteration": 0,
                           "restored_success_rate": 0.8}}


def test_an_added_skill_says_when_which_sequence_its_training_and_the_return_around_it(tmp_path):
    text = summarize_run(run_folder(tmp_path, events=[candidates(i, 3.0) for i in range(20)]
                                    + [ADDED]))
    assert text.splitlines()[0] == (f"What happened in {tmp_path} (demo, seed 3, env "
                                    "me/Env-v0): 20 of 20 iterations.")
    assert ("Skill asa_1 added after iteration 9, for the sequence [1, 2, 2] (left, up, up) "
            "(count 40, f-score 20.00).") in text
    assert ("Its training: 2 training iterations in 12 s; success rate 0.750 in the last one; "
            "kept its best iteration (0, success rate 0.800); the replayed sequence itself "
            "reached the goal in 90% of its starts.") in text
    # returns 0..19 halved: iterations 0-9 before (mean 2.25), 10-19 with it (mean 7.25)
    assert "2.250 over the 10 iteration(s) up to it, 7.250 over the last 10 of the 10 with it" \
        in text
    assert "No skill added" not in text and "flat at 0" not in text
    assert text.splitlines()[-1].startswith(f"Where to look, in {tmp_path}: events.jsonl")


def test_a_skill_added_in_the_last_iteration_has_no_return_after_it(tmp_path):
    text = summarize_run(run_folder(tmp_path, iterations=10, events=[ADDED]))
    assert "No iteration ran with it yet." in text


def test_a_reference_skill_is_named_as_such(tmp_path):
    event = {"event": "skill_added", "iteration": 4, "name": "ideal", "source": "reference"}
    text = summarize_run(run_folder(tmp_path, events=[event]))
    assert "Reference skill 'ideal' added after iteration 4" in text


def test_nothing_added_because_the_rule_is_never(tmp_path):
    text = summarize_run(run_folder(tmp_path, spec={"decision_rule": {"kind": "never"}},
                                    events=[candidates(0, 9.0)]))
    assert "No skill added: the decision rule is 'never' (a run without ASA" in text


def test_nothing_added_because_the_detector_listed_no_candidate(tmp_path):
    text = summarize_run(run_folder(tmp_path, events=[candidates(i) for i in range(20)]))
    assert ("No skill added: the detector listed no candidate in any of the 20 iterations "
            "(detector min_count 20, min_f_score 2.0)") in text


def test_nothing_added_because_the_entropy_guard_held(tmp_path):
    entropy = [0.99 - 0.01 * i for i in range(20)]  # lowest 0.80 at iteration 19
    text = summarize_run(run_folder(tmp_path, entropy=entropy,
                                    events=[candidates(i, 2.0 + i) for i in range(20)]))
    assert ("the detector listed candidates in 20 of 20 iterations (best f-score 21.00, "
            "iteration 19), but the entropy guard held in every iteration: policy_entropy "
            "stayed above the rule's max_policy_entropy 0.5 (lowest 0.800, iteration 19)") in text


def test_nothing_added_otherwise_names_the_rule_and_its_parameters(tmp_path):
    text = summarize_run(run_folder(tmp_path, entropy=[0.2] * 20,
                                    events=[candidates(i, 3.0) for i in range(20)]))
    assert ("but none passed the decision rule 'f_score_jump' (factor 1.5, "
            "max_policy_entropy 0.5)") in text


def test_nothing_added_by_a_manual_rule_says_what_its_iterations_had(tmp_path):
    rule = {"decision_rule": {"kind": "manual", "iterations": [5]}}
    events = [candidates(i, None if i == 5 else 3.0) for i in range(20)]
    text = summarize_run(run_folder(tmp_path, spec=rule, events=events))
    assert "the manual rule adds only at iterations [5], and the detector listed no candidate " \
        "there" in text
    rule = {"decision_rule": {"kind": "manual", "iterations": [50]}}
    text = summarize_run(run_folder(tmp_path, spec=rule, events=events))
    assert "only at iterations [50], and none of them ran" in text


def test_no_reward_on_coin_gatherer_names_the_grid_for_a_short_and_a_full_run(tmp_path):
    coin = {"env": {"kind": "asa/CoinGatherer-v0"}}
    short = summarize_run(run_folder(tmp_path, iterations=7, returns=[0.0] * 7, spec=coin,
                                     events=[ADDED | {"iteration": 5}]))
    assert ("The return was 0 in all 7 iterations, so curve.png is flat at 0: the high level has "
            "not delivered a coin yet; 7 iterations are few (in results/coin_gatherer/, 2 of 8 "
            "seeds never delivered a coin in 300 iterations") in short
    full = summarize_run(run_folder(tmp_path, iterations=300, returns=[0.0] * 300, spec=coin))
    assert "the high level never delivered a coin. At this budget that happens on about 1 seed " \
        "in 4 (in results/coin_gatherer/" in full
    assert "Exact numbers differ between machines" in full
    other = summarize_run(run_folder(tmp_path, iterations=30, returns=[0.0] * 30))
    assert "flat at 0: the high level collected no reward." in other


def test_missing_or_damaged_files_are_reported_not_raised(tmp_path):
    assert "metrics.csv is missing" in summarize_run(tmp_path)
    assert "spec.yaml could not be read" in summarize_run(tmp_path)
    folder = run_folder(tmp_path, events=[ADDED])
    with open(folder / "events.jsonl", "a") as f:
        f.write("{not json\n")
    text = summarize_run(folder)
    assert "events.jsonl has 1 line(s) that are not JSON" in text
    assert "Skill asa_1 added after iteration 9" in text
