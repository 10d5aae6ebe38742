"""Tests of asa_plugin.detection.trie: trie counts, null count, f-score ranking, candidates, files."""

from __future__ import annotations

import importlib.util
import json
import math
import re
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from asa_plugin.contracts.records import Batch, Trajectory
from asa_plugin.detection.candidates import TrieDetector, detect, detect_file
from asa_plugin.detection.param_checks import MAX_SEQUENCE_LENGTH
from asa_plugin.detection.params import TrieDetectorParams
from asa_plugin.detection.trajectory_files import (
    TrajectoryFileError,
    load_batch_jsonl,
    load_trajectories_jsonl,
)
from asa_plugin.detection.trie import (
    MAX_SKILLS,
    SubsequenceTrie,
    null_count,
    skill_probabilities,
    window_count,
)

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "asa_plugin" / "data" / "sample_trajectories.jsonl"
PLANTED_IN_SAMPLE = (2, 2, 5, 8, 8)  # benchmarks/make_sample_trajectories.py PLANTED

sequences = st.lists(st.lists(st.integers(0, 3), max_size=12), max_size=6)


def brute_force_occurrences(seqs, min_length, max_length):
    occ = defaultdict(list)
    for j, s in enumerate(seqs):
        for m in range(min_length, max_length + 1):
            for t in range(len(s) - m + 1):
                occ[tuple(s[t : t + m])].append((j, t))
    return occ


def make_trajectory(skills, j=0):
    """Observation t of trajectory j is (j, t); state t is the string 'j:t'."""
    obs = [[j, t] for t in range(len(skills) + 1)]
    states = [f"{j}:{t}" for t in range(len(skills) + 1)]
    return Trajectory.from_arrays(skills, obs, states)


# ---- trie -----------------------------------------------------------------------------------


@settings(max_examples=150, deadline=None)
@given(seqs=sequences, min_length=st.integers(2, 4), extra=st.integers(0, 2))
def test_trie_counts_and_occurrences_equal_brute_force(seqs, min_length, extra):
    max_length = min_length + extra
    trie = SubsequenceTrie(min_length, max_length)
    for j, s in enumerate(seqs):
        trie.add(s, j)
    expected = brute_force_occurrences(seqs, min_length, max_length)

    assert dict(trie.items()) == {k: len(v) for k, v in expected.items()}
    assert len(trie) == len(expected)
    for seq, occ in expected.items():
        assert trie.count(seq) == len(occ)
        assert trie.occurrences(seq).tolist() == [list(o) for o in occ]
    absent = (4,) * min_length  # skill 4 never drawn
    assert trie.count(absent) == 0
    assert trie.occurrences(absent).shape == (0, 2)


def test_trie_counts_overlapping_occurrences_and_respects_trajectory_boundaries():
    trie = SubsequenceTrie(2, 3)
    trie.add([1, 1, 1], 7)
    trie.add([1], 8)  # too short for any window
    trie.add([1, 2], 9)
    assert trie.count((1, 1)) == 2
    assert trie.count((1, 1, 1)) == 1
    assert trie.count((1, 2)) == 1
    assert trie.count((1, 1, 2)) == 0  # would span two trajectories
    assert trie.occurrences((1, 1)).tolist() == [[7, 0], [7, 1]]


def test_trie_rebuilds_after_more_additions():
    trie = SubsequenceTrie(2, 2)
    trie.add([0, 1], 0)
    assert trie.count((0, 1)) == 1
    trie.add([0, 1, 5], 1)  # larger skill index than before
    assert trie.count((0, 1)) == 2
    assert trie.count((1, 5)) == 1


def test_trie_rejects_bad_lengths_and_queries():
    with pytest.raises(ValueError, match="You must use min_length >= 2"):
        SubsequenceTrie(1, 3)
    with pytest.raises(ValueError, match="You must use max_length >= min_length"):
        SubsequenceTrie(3, 2)
    trie = SubsequenceTrie(2, 3)
    trie.add([0, 1, 2, 3], 0)
    with pytest.raises(ValueError, match="counts lengths 2..3"):
        trie.count((0, 1, 2, 3))
    with pytest.raises(ValueError, match="negative skill index"):
        trie.add([0, -1], 1)


# ---- skill probabilities and null count -----------------------------------------------------


def test_skill_probabilities_empirical_and_uniform():
    batch = Batch([make_trajectory([0, 0, 1]), make_trajectory([0, 2, 2, 2], 1)], n_skills=4)
    np.testing.assert_allclose(skill_probabilities(batch, 4), [3 / 7, 1 / 7, 3 / 7, 0.0])
    np.testing.assert_allclose(skill_probabilities(batch, 4, "uniform"), [0.25] * 4)
    with pytest.raises(ValueError, match=r"skill index 2, outside 0..1; you must pass n_skills"):
        skill_probabilities(batch, 2)
    with pytest.raises(ValueError, match="'empirical' or 'uniform'"):
        skill_probabilities(batch, 4, "zipf")


@settings(max_examples=100, deadline=None)
@given(
    m=st.integers(2, 5),
    extra=st.lists(st.integers(0, 20), min_size=1, max_size=8),
    p_seq=st.lists(st.floats(0.01, 1.0), min_size=5, max_size=5),
)
def test_null_count_equals_paper_formula_when_every_trajectory_holds_a_window(m, extra, p_seq):
    lengths = [m - 1 + e for e in extra]  # every |tau| >= m - 1
    paper = (sum(lengths) - (m - 1) * len(lengths)) * math.prod(p_seq[:m])
    assert null_count(m, lengths, p_seq[:m]) == pytest.approx(paper, rel=1e-12)


def test_null_count_ignores_trajectories_too_short_for_a_window():
    # the paper's formula would give (1 + 10 - 2 * 2) = 7 windows; there are 0 + 8
    assert window_count(3, [1, 10]) == 8
    assert null_count(3, [1, 10], [0.5, 0.5, 0.5]) == pytest.approx(8 * 0.125)
    assert null_count(3, [0, 1, 2], [0.5] * 3) == 0.0
    with pytest.raises(ValueError, match="one per skill"):
        null_count(3, [10], [0.5, 0.5])


# ---- detect ---------------------------------------------------------------------------------


def test_detect_scores_a_hand_computed_example():
    # 8 steps, p(0) = p(1) = 3/8, p(2) = 2/8; (0, 1) occurs 3 times in 7 windows
    batch = Batch([make_trajectory([0, 1, 0, 1, 2, 0, 1, 2])], n_skills=3)
    top = detect(batch, max_length=2, min_count=1, min_f_score=0.0)
    by_skills = {c.skills: c for c in top}
    c = by_skills[(0, 1)]
    assert c.count == 3
    assert c.null_count == pytest.approx(7 * (3 / 8) * (3 / 8))
    assert c.f_score == pytest.approx(3 / (7 * 9 / 64))


@settings(max_examples=80, deadline=None)
@given(
    seqs=st.lists(st.lists(st.integers(0, 3), max_size=15), min_size=1, max_size=6),
    min_count=st.integers(1, 3),
    min_f_score=st.sampled_from([0.0, 1.0, 2.5]),
    null_model=st.sampled_from(["empirical", "uniform"]),
)
def test_detect_returns_exactly_the_passing_sequences_ranked(
    seqs, min_count, min_f_score, null_model
):
    batch = Batch([make_trajectory(s, j) for j, s in enumerate(seqs)], n_skills=4)
    got = detect(batch, 2, 4, min_count, min_f_score, null_model)

    occ = brute_force_occurrences(seqs, 2, 4)
    n = sum(len(s) for s in seqs)
    if n == 0:
        assert got == []
        return
    p = Counter(k for s in seqs for k in s)
    prob = [p[k] / n for k in range(4)] if null_model == "empirical" else [0.25] * 4
    expected = {}
    for seq, o in occ.items():
        windows = sum(max(0, len(s) - len(seq) + 1) for s in seqs)
        f = len(o) / (windows * math.prod(prob[k] for k in seq))
        if len(o) >= min_count and f >= min_f_score:
            expected[seq] = f
    assert {c.skills for c in got} == set(expected)
    for c in got:
        assert c.f_score == pytest.approx(expected[c.skills], rel=1e-9)
        assert c.count >= min_count and c.f_score >= min_f_score
    keys = [(-c.f_score, -c.count, -c.length, c.skills) for c in got]
    assert keys == sorted(keys)


def test_ranking_breaks_ties_by_count_then_length():
    # uniform null: f = C / (windows * 0.5^m); (0, 0) and (0, 1) patterns with chosen counts
    batch = Batch([make_trajectory([0, 1] * 4 + [0])], n_skills=2)
    got = detect(batch, 2, 3, min_count=1, min_f_score=0.0, null_model="uniform")
    f = {c.skills: (c.f_score, c.count) for c in got}
    # (0,1): 4 of 8 windows -> f 2.0; (0,1,0): 4 of 7 -> f 4.57; (1,0,1): 3 of 7 -> f 3.43
    assert f[(0, 1)] == (pytest.approx(2.0), 4)
    assert [c.skills for c in got][:2] == [(0, 1, 0), (1, 0, 1)]
    # equal f-scores: the more frequent first, then the longer one
    same_f = Batch([make_trajectory([0, 1, 2, 3]), make_trajectory([0, 1, 2, 3], 1)], 4)
    got = detect(same_f, 2, 2, min_count=1, min_f_score=0.0, null_model="uniform")
    assert [c.skills for c in got] == [(0, 1), (1, 2), (2, 3)]  # same f, same count: lexical


def test_filters_min_count_and_min_f_score():
    batch = Batch([make_trajectory([0, 1] * 10 + [2, 3, 2, 3])], n_skills=4)
    counts = {c.skills: c.count for c in detect(batch, 2, 2, min_count=1, min_f_score=0.0)}
    assert counts[(0, 1)] == 10 and counts[(2, 3)] == 2
    kept = detect(batch, 2, 2, min_count=3, min_f_score=0.0)
    assert all(c.count >= 3 for c in kept) and (2, 3) not in {c.skills for c in kept}
    f_scores = sorted(c.f_score for c in detect(batch, 2, 2, min_count=1, min_f_score=0.0))
    cut = f_scores[len(f_scores) // 2]
    assert all(c.f_score >= cut for c in detect(batch, 2, 2, min_count=1, min_f_score=cut))
    assert len(detect(batch, 2, 2, min_count=1, min_f_score=cut)) < len(f_scores)
    assert len(detect(batch, 2, 2, min_count=1, min_f_score=0.0, top_k=2)) == 2


def test_candidates_carry_start_and_end_observations_and_states_of_each_occurrence():
    batch = Batch(
        [
            make_trajectory([5, 0, 1, 2, 0, 1, 2], 0),
            make_trajectory([], 1),
            make_trajectory([0, 1, 2, 4], 2),
        ],
        n_skills=6,
    )
    (c,) = [c for c in detect(batch, 3, 3, min_count=1, min_f_score=0.0) if c.skills == (0, 1, 2)]
    assert c.count == 3
    np.testing.assert_array_equal(c.start_observations, [[0, 1], [0, 4], [2, 0]])
    np.testing.assert_array_equal(c.end_observations, [[0, 4], [0, 7], [2, 3]])
    assert c.start_states == ["0:1", "0:4", "2:0"]
    assert c.end_states == ["0:4", "0:7", "2:3"]


def test_detect_handles_empty_batches_and_validates_arguments():
    assert detect(Batch([], n_skills=3)) == []
    assert detect(Batch([make_trajectory([])], n_skills=3)) == []
    with pytest.raises(ValueError, match="You must use min_length >= 2"):
        detect(Batch([], n_skills=3), min_length=1)
    with pytest.raises(ValueError, match="top_k >= 1"):
        detect(Batch([], n_skills=3), top_k=0)


@pytest.mark.parametrize(
    "options, message",
    [
        ({"min_count": 0}, "min_count=0 is below 1: it is how often a candidate must occur"),
        ({"min_count": 2.5}, "min_count=2.5 is not an integer"),
        ({"min_f_score": float("nan")}, "min_f_score=nan is not a finite number >= 0"),
        ({"min_f_score": -1.0}, "min_f_score=-1.0 is not a finite number >= 0"),
        ({"max_length": 21}, ("max_length=21 is too large: the count keeps every window of "
                              "every length up to it, so time and memory grow with its square")),
        ({"max_duration": 0}, "max_duration=0 is below 1"),
        ({"null_model": "zipf"}, "null_model='zipf' is unknown"),
    ],
)
def test_detect_refuses_bad_options_before_counting(options, message):
    batch = Batch([make_trajectory([0, 1] * 5)], n_skills=2)
    with pytest.raises(ValueError, match=re.escape(message)):
        detect(batch, **options)
    with pytest.raises(ValueError, match=re.escape(message)):
        detect(Batch([], n_skills=2), **options)  # also when there is nothing to count


def test_detect_bounds_the_skill_set_and_the_trie_bounds_the_length():
    with pytest.raises(ValueError, match="n_skills=100001 .* above 100000"):
        detect(Batch([make_trajectory([0, 1])], n_skills=MAX_SKILLS + 1))
    with pytest.raises(ValueError, match="above 100000"):  # inferred from a stray index
        detect([make_trajectory([0, 10**12])])
    with pytest.raises(ValueError, match="You must use max_length <= 20"):
        SubsequenceTrie(2, MAX_SEQUENCE_LENGTH + 1)
    with pytest.raises(ValidationError, match="You must use max_length <= 20"):
        TrieDetectorParams(max_length=100_000)
    assert SubsequenceTrie(2, MAX_SEQUENCE_LENGTH).max_length == 20


def test_planted_sequence_is_found_on_top_of_the_sample_data():
    batch = load_batch_jsonl(SAMPLE)
    assert batch.n_skills == 10 and len(batch.trajectories) == 100
    top = TrieDetector().detect(batch)[0]
    assert top.skills == PLANTED_IN_SAMPLE
    assert top.start_observations.shape == top.end_observations.shape == (top.count, 2)
    # skill k moves by 0.1 in direction 2 pi k / 10, so each occurrence's end minus start is
    # the sum of the planted skills' moves (up to the generator's small noise)
    angles = 2 * np.pi * np.array(PLANTED_IN_SAMPLE) / 10
    move = 0.1 * np.array([np.cos(angles).sum(), np.sin(angles).sum()])
    displacement = top.end_observations - top.start_observations
    assert np.abs(displacement - move).max() < 0.1
    first = detect_file(SAMPLE, top_k=1)
    assert first[0]["skills"] == list(PLANTED_IN_SAMPLE)
    assert SAMPLE.stat().st_size < 300 * 1024


def test_sample_data_generator_is_seeded_and_matches_the_shipped_file(tmp_path):
    spec = importlib.util.spec_from_file_location(
        "make_sample_trajectories", ROOT / "benchmarks" / "make_sample_trajectories.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.PLANTED == PLANTED_IN_SAMPLE
    out = module.write_sample_trajectories(tmp_path / "s.jsonl", seed=0)
    assert out.read_bytes() == SAMPLE.read_bytes()
    other = module.write_sample_trajectories(tmp_path / "t.jsonl", seed=1)
    assert other.read_bytes() != SAMPLE.read_bytes()


# ---- detector strategy ----------------------------------------------------------------------


def test_trie_detector_params_validate_with_actionable_messages():
    assert TrieDetectorParams().model_dump() == {
        "min_length": 2,
        "max_length": 5,
        "min_count": 10,
        "min_f_score": 2.0,
        "null_model": "empirical",
        "max_duration": None,
        "drop_last_step": False,
    }
    with pytest.raises(ValidationError, match="You must use min_length >= 2"):
        TrieDetectorParams(min_length=1)
    with pytest.raises(ValidationError, match="You must use max_length >= min_length"):
        TrieDetector(min_length=4, max_length=3)
    with pytest.raises(ValidationError, match="extra"):
        TrieDetectorParams(kind="trie")
    with pytest.raises(ValidationError):
        TrieDetectorParams(null_model="zipf")


def test_trie_detector_uses_its_parameters():
    batch = load_batch_jsonl(SAMPLE)
    got = TrieDetector(max_length=3, min_count=5, null_model="uniform").detect(batch)
    want = detect(batch, max_length=3, min_count=5, null_model="uniform")
    assert [c.summary() for c in got] == [c.summary() for c in want]
    assert max(c.length for c in got) == 3


# ---- JSON-lines files -----------------------------------------------------------------------


def write_lines(tmp_path, *lines):
    path = tmp_path / "t.jsonl"
    path.write_text("\n".join(lines) + "\n")
    return path


GOOD = json.dumps({"skills": [0, 1], "observations": [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]})


def test_load_trajectories_jsonl_reads_lines_and_skips_blank_ones(tmp_path):
    path = write_lines(
        tmp_path, GOOD, "", "   ", json.dumps({"skills": [], "observations": [[2, 2]]})
    )
    trajectories = load_trajectories_jsonl(path)
    assert [t.skills.tolist() for t in trajectories] == [[0, 1], []]
    np.testing.assert_array_equal(trajectories[0].observations, [[0, 0], [1, 0], [1, 1]])
    assert load_batch_jsonl(path).n_skills == 2
    assert load_batch_jsonl(path, n_skills=5).n_skills == 5


@pytest.mark.parametrize(
    "line, message",
    [
        (
            "{not json",
            (
                "invalid JSON (Expecting property name enclosed in double quotes at column 2)"
                '; each line must be {"skills": [int, ...], "observations": [[float, ...], ...]}'
            ),
        ),
        ("[1, 2]", "expected a JSON object, got list; each line must be"),
        ('{"skills": [0]}', 'missing key "observations"; each line must be'),
        (
            '{"skills": [0], "observations": [[0], [1]], "reward": 1}',
            'unknown key(s) [\'reward\']; use only "skills" and "observations"',
        ),
        (
            '{"skills": [0, -1], "observations": [[0], [1], [2]]}',
            "skills[1] is -1, below 0; write skill indices as integers >= 0, like [0, 3, 1]",
        ),
        ('{"skills": [0.5], "observations": [[0], [1]]}', "skills[0] is 0.5, not an integer"),
        (
            '{"skills": [0], "observations": [[0], ["a"]]}',
            'observations[1][0] is "a", not a number; write one observation per row, like',
        ),
        (
            '{"skills": [0, 1], "observations": [[0], [1]]}',
            (
                "observations has 2 rows but skills has 2 entries; give len(skills) + 1 = 3 "
                "observations (one before each skill and one after the last)"
            ),
        ),
        (
            '{"skills": [0], "observations": [[0, 1], [1]]}',
            (
                "observations[1] has 1 value but observations[0] has 2 values; every observation "
                "in the file must have the same number of values"
            ),
        ),
        (
            '{"skills": [0], "observations": [[0, 0], [1, NaN]]}',
            "observations[1][1] is NaN; every observation value must be a finite number",
        ),
        (
            '{"skills": [123456], "observations": [[0], [1]]}',
            "skills[0] is 123456, above the largest skill index accepted (99999); number the",
        ),
    ],
)
def test_jsonl_errors_name_file_and_line_and_say_how_to_fix(tmp_path, line, message):
    path = write_lines(tmp_path, GOOD, "", line)
    with pytest.raises(TrajectoryFileError) as info:
        load_trajectories_jsonl(path)
    assert str(info.value).startswith(f"{path}:3: {message}")
    assert isinstance(info.value, ValueError)


def test_jsonl_observation_size_must_match_earlier_lines(tmp_path):
    path = write_lines(tmp_path, GOOD, '{"skills": [1], "observations": [[0, 1, 2], [1, 1, 1]]}')
    with pytest.raises(
        TrajectoryFileError, match=":2: observations have 3 values per row but line 1 has 2 values"
    ):
        load_trajectories_jsonl(path)


def test_jsonl_missing_file_and_too_small_n_skills(tmp_path):
    missing = tmp_path / "nope.jsonl"
    with pytest.raises(TrajectoryFileError, match=f"{missing}: cannot read the file"):
        load_trajectories_jsonl(missing)
    path = write_lines(tmp_path, GOOD)
    with pytest.raises(TrajectoryFileError, match=":1: skills.1. is 1, not below n_skills=1; "):
        load_batch_jsonl(path, n_skills=1)


def test_detect_file_returns_json_serialisable_summaries_best_first():
    summaries = detect_file(SAMPLE, min_length=2, max_length=3, min_count=20, min_f_score=1.0)
    assert json.loads(json.dumps(summaries)) == summaries
    assert set(summaries[0]) == {"skills", "count", "null_count", "f_score"}
    f_scores = [s["f_score"] for s in summaries]
    assert f_scores == sorted(f_scores, reverse=True)
    assert all(s["count"] >= 20 and 2 <= len(s["skills"]) <= 3 for s in summaries)


def test_max_duration_drops_sequences_that_took_longer_than_a_new_skill_may_run():
    # [0, 1] recurs with 4 + 4 primitive steps; [2, 3] recurs as often with 1 + 1
    def tau(durations):
        obs = np.zeros((9, 1), dtype=np.float32)
        t = Trajectory.from_arrays([0, 1, 2, 3, 0, 1, 2, 3], obs)
        for step, d in zip(t.steps, durations):
            step.low_level_steps = d
        return t

    batch = Batch([tau([4, 4, 1, 1, 4, 4, 1, 1]) for _ in range(10)], n_skills=5)
    everything = detect(batch, min_count=5, min_f_score=0.0)
    assert (0, 1) in [c.skills for c in everything] and (2, 3) in [c.skills for c in everything]
    kept = detect(batch, min_count=5, min_f_score=0.0, max_duration=7)
    # every kept candidate took at most 7 steps, e.g. [2, 3] (2 steps) and [1, 2, 3] (6)
    assert (2, 3) in [c.skills for c in kept] and (1, 2, 3) in [c.skills for c in kept]
    assert all(c.skills not in [(0, 1), (3, 0, 1), (0, 1, 2)] for c in kept)
    assert [c.skills for c in kept] == [c.skills for c in everything
                                        if c.skills in {k.skills for k in kept}]
    # top_k counts only kept candidates; the order is unchanged
    assert [c.skills for c in detect(batch, min_count=5, min_f_score=0.0, max_duration=7,
                                     top_k=2)] == [c.skills for c in kept[:2]]
    # an empty trajectory in the batch does not shift the step counts
    batch.trajectories.insert(3, Trajectory())
    assert [c.skills for c in detect(batch, min_count=5, min_f_score=0.0,
                                     max_duration=7)] == [c.skills for c in kept]


# ---- asa_original: the original code's detector ----------------------------------------------


def test_the_original_detector_settings_give_the_original_codes_f_scores():
    """The original code's online detector (utils/path_trie.py of the original repository):
    uniform null ``C_H = (N - E (m - 1)) / n**m`` over N steps in E trajectories, counts taken
    without each trajectory's last skill. On this batch of two trajectories (N = 17, E = 2,
    n = 2), by hand:
      m = 3: C_H = 13 / 8;  [0, 0, 0] occurs twice in tau_1[:-1] -> f = 2 / 1.625 = 1.2308,
             [0, 1, 0] once (in tau_2[:-1]; tau_1's is cut with its last skill) -> 0.6154;
      m = 4: C_H = 11 / 16; [1, 0, 0, 0] twice -> 2.9091;
      m = 5: C_H = 9 / 32;  [1, 1, 0, 0, 0] twice -> 7.1111."""
    tau_1 = [1, 1, 0, 0, 0, 1, 1, 1, 0, 0, 0, 1, 0]
    tau_2 = [0, 1, 0, 1]
    batch = Batch([make_trajectory(tau_1, 0), make_trajectory(tau_2, 1)], n_skills=2)
    detector = TrieDetector(min_length=3, max_length=5, min_count=1, min_f_score=0.0,
                            null_model="uniform", drop_last_step=True)
    f = {c.skills: c.f_score for c in detector.detect(batch)}
    assert f[(0, 0, 0)] == pytest.approx(2 / (13 / 8))
    assert f[(0, 1, 0)] == pytest.approx(1 / (13 / 8))
    assert f[(1, 0, 0, 0)] == pytest.approx(2 / (11 / 16))
    assert f[(1, 1, 0, 0, 0)] == pytest.approx(2 / (9 / 32))
    # the last skills are not counted: [1, 0, 1] ends tau_2, [0, 1, 0] ends tau_1
    assert (1, 0, 1) not in f
    counted = {c.skills: c.count for c in detect(batch, 3, 5, 1, 0.0, "uniform")}
    assert counted[(0, 1, 0)] == 2 and counted[(1, 0, 1)] == 1
    # occurrences still point at the right observations: [0, 1, 0] starts at step 0 of tau_2
    (candidate,) = [c for c in detector.detect(batch) if c.skills == (0, 1, 0)]
    assert candidate.start_observations.tolist() == [[1, 0]]
    assert candidate.end_observations.tolist() == [[1, 3]]
