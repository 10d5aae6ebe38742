"""`asa detect` and trajectory files refuse bad input cleanly; good input still detects the same.

Every file of ``tests/bad_inputs/detect/`` (one bad case each, expected message in
``expected.json``) and every bad flag goes through ``asa_plugin.cli.main`` in-process: exit 2,
``asa detect: error: FILE:LINE: problem; fix`` on stderr (the field named when there is one),
nothing on stdout, no traceback, in under a second.
"""

from __future__ import annotations

import json
import time
import tracemalloc
from fnmatch import fnmatch
from pathlib import Path

import numpy as np
import pytest

from asa_plugin import cli
from asa_plugin.contracts.records import Batch, Trajectory
from asa_plugin.detection.candidates import detect, detect_file
from asa_plugin.detection.param_checks import MAX_SEQUENCE_LENGTH
from asa_plugin.detection.trajectory_files import (
    LoggedTrajectory,
    TrajectoryFileError,
    iter_trajectories_jsonl,
    load_batch_jsonl,
    load_trajectories_jsonl,
    sample_trajectories_path,
)
from asa_plugin.detection.trie import MAX_SKILLS

ROOT = Path(__file__).resolve().parents[1]
CORPUS = Path(__file__).resolve().parent / "bad_inputs" / "detect"
EXPECTED = {k: v for k, v in json.loads((CORPUS / "expected.json").read_text()).items()
            if not k.startswith("_")}
SAMPLE = ROOT / "asa_plugin" / "data" / "sample_trajectories.jsonl"
PLANTED_IN_SAMPLE = [2, 2, 5, 8, 8]
GOOD = '{"skills": [0, 1], "observations": [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]}'


def run(capsys, *argv):
    """``asa ARGV`` in-process: (exit status, stdout, stderr, seconds)."""
    capsys.readouterr()
    start = time.perf_counter()
    try:
        code = cli.main([str(a) for a in argv])
    except SystemExit as exc:  # argparse's own errors (e.g. --top 0) exit 2 as well
        code = exc.code
    seconds = time.perf_counter() - start
    out, err = capsys.readouterr()
    return code, out, err, seconds


def assert_refused(code, out, err, seconds):
    assert code == 2, err
    assert out == ""  # nothing half-done: no partial result
    assert "Traceback" not in err
    assert seconds < 1.0, f"took {seconds:.2f} s"


# ---- the corpus: one bad file each ---------------------------------------------------------


def test_every_corpus_file_has_an_expected_message_and_the_files_stay_small():
    files = sorted(p.name for p in CORPUS.iterdir() if p.name != "expected.json")
    assert files == sorted(EXPECTED)
    assert all((CORPUS / name).stat().st_size < 20_000 for name in files)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_bad_file_is_refused_with_file_line_field_and_fix(name, capsys):
    case = EXPECTED[name]
    path = CORPUS / name
    code, out, err, seconds = run(capsys, "detect", path, *case.get("args", []))
    assert_refused(code, out, err, seconds)
    assert err.startswith(f"asa detect: error: {path}:{case['line']}: {case['problem']}"), err
    assert err.count("\n") == 1  # one line
    where, _, fix = err.partition("; ")
    assert case["fix"] in fix, err
    if case["field"]:
        assert case["field"] in where, err


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_the_library_refuses_the_same_files_with_the_same_message(name):
    case = EXPECTED[name]
    path = CORPUS / name
    n_skills = int(case["args"][1]) if case.get("args") else None
    with pytest.raises(TrajectoryFileError) as info:
        detect_file(path, n_skills=n_skills)
    assert str(info.value).startswith(f"{path}:{case['line']}: {case['problem']}")
    assert isinstance(info.value, ValueError)


# ---- bad flags ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "flags, says",
    [
        (["--min-count", "-1"], ("--min-count -1 is below 1: it is how often a candidate "
                                 "must occur in the batch; you must use --min-count >= 1")),
        (["--min-count", "0"], "--min-count 0 is below 1"),
        (["--min-f-score", "nan"], "--min-f-score nan is not a finite number >= 0"),
        (["--min-f-score", "inf"], "--min-f-score inf is not a finite number >= 0"),
        (["--min-f-score", "-0.5"], "--min-f-score -0.5 is not a finite number >= 0"),
        (["--max-length", "100000"], ("--max-length 100000 is too large: the count keeps every "
                                      "window of every length up to it, so time and memory grow "
                                      "with its square")),
        (["--max-length", str(MAX_SEQUENCE_LENGTH + 1)], "You must use --max-length <= 20"),
        (["--min-length", "1"], ("--min-length 1 is too small: a skill sequence has at least 2 "
                                 "skills. You must use --min-length >= 2.")),
        (["--min-length", "4", "--max-length", "3"],
         ("--max-length 3 is smaller than --min-length 4. You must use --max-length >= "
          "--min-length")),
        (["--n-skills", str(MAX_SKILLS + 1)], "--n-skills 100001 is not an integer in 1..100000"),
        (["--n-skills", "5"], ":1: skills[0] is 6, not below n_skills=5"),
        (["--top", "0"], "argument --top: '0': must be >= 1"),
        (["--n-skills", "0"], "argument --n-skills: '0': must be >= 1"),
        (["--min-count", "ten"], "argument --min-count: invalid int value: 'ten'"),
        (["--null-model", "zipf"], "argument --null-model: invalid choice: 'zipf'"),
    ],
)
def test_bad_flag_is_refused_with_the_flag_and_its_fix(flags, says, capsys):
    code, out, err, seconds = run(capsys, "detect", "--sample", *flags)
    assert_refused(code, out, err, seconds)
    assert says in err


def test_flags_are_checked_before_the_file_is_read(capsys):
    code, out, err, seconds = run(capsys, "detect", CORPUS / "observation_nan.jsonl",
                                  "--max-length", "100000")
    assert_refused(code, out, err, seconds)
    assert err.startswith("asa detect: error: --max-length 100000 is too large")


def test_file_and_sample_together_or_neither_are_refused(capsys):
    code, out, err, seconds = run(capsys, "detect")
    assert_refused(code, out, err, seconds)
    assert "needs TRAJECTORIES.jsonl, or --sample" in err
    code, out, err, seconds = run(capsys, "detect", SAMPLE, "--sample")
    assert_refused(code, out, err, seconds)
    assert "not both" in err


def test_missing_file_and_directory_name_the_path(tmp_path, capsys):
    for path, reason in [(tmp_path / "nope.jsonl", "No such file"), (tmp_path, "directory")]:
        code, out, err, seconds = run(capsys, "detect", path)
        assert_refused(code, out, err, seconds)
        assert err.startswith(f"asa detect: error: {path}: cannot read the file (")
        assert reason in err
        assert "pass the path of an existing .jsonl trajectory file" in err


# ---- good input -----------------------------------------------------------------------------


def test_sample_flag_runs_on_the_packaged_sample_file(capsys):
    path = sample_trajectories_path()
    assert path.is_file() and path.read_bytes() == SAMPLE.read_bytes()
    code, out, err, _ = run(capsys, "detect", "--sample", "--top", "3", "--json")
    assert (code, err) == (0, "")
    top = json.loads(out)
    assert top[0]["skills"] == PLANTED_IN_SAMPLE and len(top) == 3
    assert run(capsys, "detect", SAMPLE, "--top", "3", "--json")[1] == out


def test_pyproject_ships_the_sample_file_as_package_data():
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    patterns = pyproject["tool"]["setuptools"]["package-data"]["asa_plugin"]
    relative = sample_trajectories_path().relative_to(ROOT / "asa_plugin").as_posix()
    assert any(fnmatch(relative, pattern) for pattern in patterns), (relative, patterns)


def old_reader(path):
    """Today's reader before streaming: the whole text, one Trajectory of step objects a line."""
    return [Trajectory.from_arrays(r["skills"], np.asarray(r["observations"], dtype=np.float32))
            for r in map(json.loads, Path(path).read_text().splitlines())]


def same_candidates(got, want):
    assert [c.summary() for c in got] == [c.summary() for c in want]
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a.start_observations, b.start_observations)
        np.testing.assert_array_equal(a.end_observations, b.end_observations)
        assert a.start_states == b.start_states and a.end_states == b.end_states


@pytest.mark.slow  # several seconds
@pytest.mark.parametrize("options", [{}, {"min_count": 3, "max_length": 7, "min_f_score": 0.5},
                                     {"null_model": "uniform", "top_k": 5, "max_duration": 3}])
def test_streamed_file_gives_the_same_candidates_as_before(tmp_path, options):
    # the sample three times over, with blank lines, CRLF line ends and a byte-order mark
    lines = SAMPLE.read_text().splitlines()
    path = tmp_path / "log.jsonl"
    path.write_bytes(b"\xef\xbb\xbf" + "\r\n".join(lines + [""] + lines + ["  "] + lines).encode())
    plain = tmp_path / "plain.jsonl"
    plain.write_text("\n".join(lines * 3) + "\n")
    streamed = load_batch_jsonl(path)
    assert len(streamed.trajectories) == 300 and streamed.n_skills == 10
    assert all(isinstance(t, LoggedTrajectory) for t in streamed.trajectories)
    before = Batch(old_reader(plain), n_skills=10)
    want = detect(before, **options)
    assert want  # something to compare
    same_candidates(detect(streamed, **options), want)
    assert detect_file(path, **options) == [c.summary() for c in want]


def test_a_first_line_without_skills_no_longer_refuses_the_file(tmp_path, capsys):
    path = tmp_path / "log.jsonl"
    path.write_text('{"skills": [], "observations": [[5.0, 5.0]]}\n' + (GOOD + "\n") * 12)
    code, out, err, _ = run(capsys, "detect", path, "--min-count", "12", "--json")
    assert (code, err) == (0, "")
    assert json.loads(out)[0]["skills"] == [0, 1]
    assert [len(t) for t in load_trajectories_jsonl(path)][:2] == [0, 2]


def test_logged_trajectory_behaves_like_a_trajectory_and_builds_steps_only_when_asked():
    skills = np.array([3, 1, 4], dtype=np.int64)
    obs = np.arange(8, dtype=np.float32).reshape(4, 2)
    logged, plain = LoggedTrajectory(skills, obs, line=7), Trajectory.from_arrays(skills, obs)
    assert isinstance(logged, Trajectory) and logged._steps is None
    assert len(logged) == 3 and logged.line == 7 and "line 7" in repr(logged)
    np.testing.assert_array_equal(logged.skills, plain.skills)
    np.testing.assert_array_equal(logged.observations, plain.observations)
    assert logged.states == plain.states == [None] * 4
    logged.skills[0] = 9  # a copy, as Trajectory.skills is
    assert logged.skills[0] == 3 and logged._steps is None
    logged.steps[0].low_level_steps = 5  # steps are built once and then kept
    assert logged.steps[0].low_level_steps == 5 and logged.skills.tolist() == [3, 1, 4]
    empty = LoggedTrajectory(np.zeros(0, dtype=np.int64), np.zeros((1, 2), dtype=np.float32))
    assert len(empty) == 0 and empty.observations.shape == (0, 0) and empty.states == []


def test_iter_trajectories_jsonl_streams_line_by_line(tmp_path):
    path = tmp_path / "log.jsonl"
    path.write_text(GOOD + "\n" + GOOD + "\nnot json\n")
    lines = iter_trajectories_jsonl(path)
    assert next(lines).line == 1 and next(lines).line == 2  # read before the bad line is met
    with pytest.raises(TrajectoryFileError, match=":3: invalid JSON"):
        next(lines)


@pytest.mark.slow  # a large file, several seconds
def test_loading_takes_about_the_memory_of_the_numbers(tmp_path):
    # measured once on a 100 MB file (the sample repeated 1671 times, 5.1 M steps): loading
    # 5.2 s, 199 MB peak resident set size (25.3 s and 2.4 GB before streaming; asa detect
    # --top 3 on it: 13.6 s, 0.92 GB, was 33.6 s, 2.9 GB). Here 1 MB, with tracemalloc.
    path = tmp_path / "big.jsonl"
    path.write_bytes(SAMPLE.read_bytes() * 17)
    size = path.stat().st_size
    tracemalloc.start()
    try:
        trajectories = load_trajectories_jsonl(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert len(trajectories) == 1700
    assert all(t._steps is None for t in trajectories)  # no per-step objects
    assert peak < 2.5 * size, f"peak {peak / size:.1f} x the file"  # 1.5 x; was 22 x
