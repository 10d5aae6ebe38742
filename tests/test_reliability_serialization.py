"""Checkpoints that cannot run code, and their integrity record (issue 28, parts 1 and 2).

* A pickle, a ``torch.save`` payload or a Stable-Baselines3 zip planted in a run folder runs
  nothing on ``asa run --resume`` or ``asa experiment`` (the payload would create a file): the
  resume is refused with one line naming ``asa convert-checkpoint --trust``.
* ``asa convert-checkpoint --trust`` rewrites a checkpoint of the earlier, pickled format
  (written here as that code wrote it) and the run then resumes to the same logs as an
  uninterrupted one.
* Flipped bytes in any checkpoint file are detected: the resume falls back to
  ``checkpoint.old``, or is refused naming the files; an edited ``spec.yaml`` is refused naming
  the field; a resume gives the logs of an uninterrupted run for the options, option-critic and
  HiPPO adapters.
"""

from __future__ import annotations

import base64
import csv
import io
import json
import pickle
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from conftest import assert_same_metrics, untimed

from asa_plugin import cli
from asa_plugin.run.checkpoints import (
    COMPLETE,
    RESUMABLE_CHANGES,
    CheckpointRefused,
    check_checkpoint,
    verify_record,
)
from asa_plugin.run.failures import RunError
from asa_plugin.run.prepare import prepare_run
from asa_plugin.storage.files import DamagedFileError, unlock_run_dir
from asa_plugin.storage.plain_data import NotPlainData

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
ADAPTERS = {
    "options": None,  # coin_gatherer.yaml's own
    "option_critic": {"kind": "option_critic", "num_envs": 4, "horizon": 10, "net_arch": [16]},
    "hippo": {"kind": "hippo", "num_envs": 4, "horizon": 10, "period_min": 2, "period_max": 4,
              "low_level_steps_per_iteration": 128, "epochs": 2, "minibatches": 2,
              "skill_net_arch": [16], "manager_net_arch": [16], "value_net_arch": [16]},
}
#: 3 iterations; a skill is trained (tiny budget) and added after iteration 1
TINY = ["steps_per_iteration=40", "adapter.num_envs=4", "checkpoint_every=1",
        "decision_rule.kind=manual", "decision_rule.iterations=[1]", "detector.min_count=2",
        "skill_training.iterations=1", "skill_training.steps_per_iteration=64",
        "skill_training.num_envs=2", "skill_training.horizon=30",
        "skill_training.warm_start_epochs=2"]


def spec_for(tmp_path: Path, adapter: str) -> Path:
    data = yaml.safe_load((EXAMPLES / "coin_gatherer.yaml").read_text())
    if ADAPTERS[adapter] is not None:
        data["adapter"] = ADAPTERS[adapter]
    path = tmp_path / f"{adapter}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def start(spec: Path, out: Path, iterations: int) -> Path:
    budget = [*TINY, f"iterations={iterations}"]
    if spec.stem == "options":
        budget.append("adapter.horizon=10")
    if spec.stem == "hippo":  # its skills are latent: nothing to replay
        budget.append("skill_training.warm_start=none")
    return prepare_run(spec, out=str(out), budget=budget, show_progress=False).run()


def set_budget(out: Path, iterations: int) -> None:
    """Extend the budget in the run's spec.yaml (a change a resume accepts)."""
    data = yaml.safe_load((out / "spec.yaml").read_text())
    data["budget"]["iterations"] = iterations
    (out / "spec.yaml").write_text(yaml.safe_dump(data, sort_keys=False))


def resume(out: Path) -> Path:
    return prepare_run(None, resume=str(out), show_progress=False).run(resume=True)


def logs(out: Path) -> tuple[list[list[str]], list[dict]]:
    """metrics.csv without wall_time and events.jsonl without training_seconds: the two logs
    as they must be byte for byte in every other field."""
    with open(out / "metrics.csv", newline="") as f:
        rows = list(csv.reader(f))
    keep = [i for i, name in enumerate(rows[0]) if name != "wall_time"]
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    for event in events:
        event.pop("training_seconds", None)
    return [[r[i] for i in keep] for r in rows], events


@pytest.fixture(scope="module")
def options_runs(tmp_path_factory):
    """The options adapter: an uninterrupted run of 3 iterations, and one stopped after 2 (its
    checkpoints hold the added skill; checkpoint.old is the one after iteration 1)."""
    tmp = tmp_path_factory.mktemp("options")
    spec = spec_for(tmp, "options")
    reference = start(spec, tmp / "reference", 3)
    stopped = start(spec, tmp / "stopped", 2)
    set_budget(stopped, 3)
    return reference, stopped


def copy_run(stopped: Path, tmp_path: Path) -> Path:
    out = tmp_path / "run"
    shutil.copytree(stopped, out, ignore=shutil.ignore_patterns(".lock"))
    return out


def asa(capsys, *argv: str) -> tuple[int, str]:
    """``asa ARGV`` in this process: exit status and stderr."""
    capsys.readouterr()
    status = cli.main(list(argv))
    return status, capsys.readouterr().err


# -- planted payloads --------------------------------------------------------------------------


class Payload:
    """Unpickling this opens ``path`` for writing: it creates the file."""

    def __init__(self, path: Path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def torch_bytes(value) -> bytes:
    buffer = io.BytesIO()
    torch.save(value, buffer)
    return buffer.getvalue()


def sb3_zip(marker: Path) -> bytes:
    """A Stable-Baselines3 model zip whose ``data`` entry holds a cloudpickled payload."""
    data = {"policy_class": {":type:": "<class 'type'>",
                             ":serialized:": base64.b64encode(pickle.dumps(Payload(marker))).decode()}}
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        archive.writestr("data", json.dumps(data))
        archive.writestr("policy.pth", torch_bytes({}))
        archive.writestr("pytorch_variables.pth", torch_bytes({}))
    return buffer.getvalue()


#: where each payload goes in a checkpoint, and how it was read before this change
PLANTS = {
    "pickle": ("runner_state.pkl", lambda marker: pickle.dumps(Payload(marker))),
    "torch": ("adapter/policy.pt", lambda marker: torch_bytes({"policy": Payload(marker)})),
    "sb3_zip": ("adapter/model.zip", sb3_zip),
    "pickle_as_npz": ("adapter/state.npz", lambda marker: pickle.dumps(Payload(marker))),
}


def unsafe_load(kind: str, path: Path) -> None:
    """Read ``path`` as the code before this change did (to show the payload is live)."""
    if kind in ("pickle", "pickle_as_npz"):
        pickle.loads(path.read_bytes())
    elif kind == "torch":
        torch.load(path, weights_only=False)
    else:
        from stable_baselines3.common.save_util import load_from_zip_file

        load_from_zip_file(path)


def plant(run_dir: Path, kind: str, marker: Path) -> Path:
    name, payload = PLANTS[kind]
    target = run_dir / "checkpoint" / name
    target.write_bytes(payload(marker))
    if kind == "pickle":  # the runner state of the earlier format
        (run_dir / "checkpoint" / "runner_state.json").unlink()
    return target


@pytest.mark.parametrize("kind", list(PLANTS))
def test_a_planted_payload_runs_nothing_on_resume(tmp_path, options_runs, capsys, kind):
    out = copy_run(options_runs[1], tmp_path)
    live = tmp_path / "control"  # the payload is real: read the old way, it creates a file
    unsafe_load(kind, _planted_copy(tmp_path, kind, live))
    assert live.exists()
    marker = tmp_path / "executed"
    target = plant(out, kind, marker)
    status, err = asa(capsys, "run", "--resume", str(out), "--quiet")
    assert not marker.exists()
    assert status == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith(f"asa run: error: {target}: ") and "can run code" in err
    assert f"asa convert-checkpoint --trust {out}" in err


def _planted_copy(tmp_path: Path, kind: str, marker: Path) -> Path:
    path = tmp_path / f"control_{kind}"
    path.write_bytes(PLANTS[kind][1](marker))
    return path


def test_a_planted_payload_runs_nothing_in_an_experiment(tmp_path, capsys):
    """``asa experiment`` resumes a run with a checkpoint: the same refusal, in its status."""
    overrides = {"budget": {"iterations": 2, "steps_per_iteration": 40},
                 "adapter": {"num_envs": 4, "horizon": 5}, "checkpoint_every": 1}
    experiment = tmp_path / "e.yaml"
    experiment.write_text(yaml.safe_dump({
        "name": "planted", "output_dir": str(tmp_path / "exp"), "seeds": [0], "workers": 1,
        "overrides": overrides,
        "conditions": [{"name": "a", "spec": str(EXAMPLES / "coin_gatherer_base.yaml")}]}))
    run_dir = tmp_path / "exp" / "runs" / "a" / "seed0"
    prepare_run(EXAMPLES / "coin_gatherer_base.yaml", out=str(run_dir), show_progress=False,
                overrides=[overrides], budget=["iterations=1"]).run()  # stopped after 1
    set_budget(run_dir, 2)
    marker = tmp_path / "executed"
    for kind in ("pickle", "sb3_zip"):
        plant(run_dir, kind, marker)
    capsys.readouterr()
    status = cli.main(["experiment", str(experiment)])
    out = capsys.readouterr().out
    assert not marker.exists()
    assert status == 1
    assert "[experiment] a seed 0 failed" in out and "can run code" in out
    assert f"asa convert-checkpoint --trust {run_dir}" in out


def test_an_adapter_that_writes_a_pickle_is_stopped_at_its_first_checkpoint(tmp_path):
    run = prepare_run(EXAMPLES / "coin_gatherer_base.yaml", out=str(tmp_path / "run"),
                      budget=["iterations=1", "steps_per_iteration=20", "adapter.num_envs=4"],
                      show_progress=False)
    save = run.adapter.save

    def save_with_a_pickle(directory):
        save(directory)
        (Path(directory) / "extra.bin").write_bytes(pickle.dumps({"weights": [1.0]}))

    run.adapter.save = save_with_a_pickle
    with pytest.raises(RunError) as info:
        run.run()
    message = str(info.value)
    assert "not checkpointing iteration 1: the adapter 'options' wrote" in message
    assert "extra.bin, a pickle" in message and "\n" not in message
    assert not (tmp_path / "run" / "checkpoint").exists()


def test_a_skill_that_cannot_be_saved_without_pickle_is_named_at_save_time(tmp_path):
    from test_hierarchical_vec_env import Duration
    from test_options_adapter import candidate_for, make_adapter

    from asa_plugin.contracts.protocols import TrainedSkill
    from asa_plugin.integration.integrators import RandomIntegrator

    class Unmarked:  # a skill of a class not marked checkpointable
        name = "unmarked"

        def __init__(self):
            self.stop_function = Duration(2)

        def reset(self, num_slots, rng):
            self.stop_function.reset(num_slots, rng)

        def begin(self, slots, start_observations):
            self.stop_function.begin(slots, start_observations)

        def act(self, observations, steps, slots):
            return np.zeros(len(slots), dtype=np.int64)

    adapter = make_adapter()
    adapter.add_skill(TrainedSkill(skill=Unmarked()), RandomIntegrator(), candidate_for(adapter))
    with pytest.raises(NotPlainData) as info:
        adapter.save(tmp_path)
    message = str(info.value)
    assert message.startswith("OptionsAdapter.save: added_skills[0] is a Unmarked ")
    assert "@asa_plugin.storage.plain_data.checkpointable" in message
    assert not list(tmp_path.iterdir())  # nothing half-written


# -- converting a checkpoint of the earlier format ---------------------------------------------


def write_earlier_format(run_dir: Path, name: str) -> None:
    """Rewrite ``run_dir/name`` as the code before this change wrote it: the runner state, the
    options adapter's state and its added skills pickled, its SB3 model as a zip, COMPLETE
    ``iteration N``, the logs' copies beside them."""
    from asa_plugin.run.loop import Run
    from asa_plugin.spec.models import load_spec

    checkpoint = run_dir / name
    spec, _ = load_spec(run_dir / "spec.yaml")
    run = Run(spec, run_dir, show_progress=False)
    run._load_checkpoint_from(checkpoint)
    adapter = run.adapter
    state = {"format": 1, "n_base_skills": adapter.n_skills - len(adapter.added_skills),
             "iteration": adapter.iteration, "batch_n_skills": adapter._batch_n_skills,
             "vec_env": adapter.vec_env.state_dict(),
             "last_episode_starts": adapter.vec_env.sampler.episode_starts.copy(),
             "rng_states": adapter._rng_states}
    for path in [checkpoint / "runner_state.json", checkpoint / "spec.yaml",
                 *(checkpoint / "adapter").iterdir()]:
        path.unlink()
    adapter.model.save(checkpoint / "adapter" / "model.zip")
    (checkpoint / "adapter" / "skills.pkl").write_bytes(pickle.dumps(adapter.added_skills))
    (checkpoint / "adapter" / "state.pkl").write_bytes(pickle.dumps(state))
    (checkpoint / "runner_state.pkl").write_bytes(pickle.dumps(run.state))
    (checkpoint / COMPLETE).write_text(f"iteration {run.state.next_iteration}\n")


def test_convert_checkpoint_trusts_and_converts_an_earlier_checkpoint_which_then_resumes(
        tmp_path, options_runs, capsys):
    reference, stopped = options_runs
    out = copy_run(stopped, tmp_path)
    for name in ("checkpoint", "checkpoint.old"):
        write_earlier_format(out, name)
    status, err = asa(capsys, "run", "--resume", str(out), "--quiet")
    assert status == 2 and f"{out / 'checkpoint' / 'adapter' / 'model.zip'}: a Stable-Baselines3 " \
        "zip (its data entry is read with cloudpickle), which can run code" in err
    assert f"asa convert-checkpoint --trust {out}" in err

    status, err = asa(capsys, "convert-checkpoint", str(out))  # without --trust: refused
    assert status == 2 and "runs any code" in err and "--trust" in err
    assert (out / "checkpoint" / "runner_state.pkl").exists()

    status, err = asa(capsys, "convert-checkpoint", "--trust", str(out))
    assert status == 0, err
    assert "this runs any code they hold" in err
    for name in ("checkpoint", "checkpoint.old"):
        assert (out / name / "runner_state.json").exists()
        assert (out / f"{name}.pickled" / "runner_state.pkl").exists()  # kept, never read
        verify_record(out / name)
    resume(out)
    assert logs(out) == logs(reference)


# -- flipped bytes, changed spec -----------------------------------------------------------------


def flip(path: Path, position: int, bits: int = 0xFF) -> None:
    data = bytearray(path.read_bytes())
    data[position] ^= bits
    path.write_bytes(bytes(data))


@pytest.mark.slow  # resumes a run per flipped byte
def test_every_flipped_byte_of_a_checkpoint_is_detected(tmp_path, options_runs):
    """At the level of the checks a resume makes before reading a checkpoint: every byte of
    COMPLETE with its lowest bit flipped (ASCII stays ASCII: ``"iteration": 2`` becomes 3), two
    with all bits flipped, and the first, middle and last byte of every other file."""
    out = copy_run(options_runs[1], tmp_path)
    checkpoint = out / "checkpoint"
    check_checkpoint(checkpoint, out, RESUMABLE_CHANGES)  # intact: passes
    files = [p for p in sorted(checkpoint.rglob("*")) if p.is_file()]
    assert {p.relative_to(checkpoint).as_posix() for p in files} == {
        COMPLETE, "runner_state.json", "spec.yaml", "metrics.csv", "events.jsonl", "logs.json",
        "adapter/policy.pt", "adapter/state.npz", "adapter/skills.npz"}
    marker = checkpoint / COMPLETE
    size = marker.stat().st_size
    for position, bits in [*((i, 0x01) for i in range(size)), (0, 0xFF), (size // 2, 0xFF)]:
        flip(marker, position, bits)
        with pytest.raises(DamagedFileError, match=str(checkpoint)):
            verify_record(checkpoint)
        flip(marker, position, bits)  # back
    for path in files:
        size = path.stat().st_size
        for position in sorted({0, size // 2, size - 1}):
            flip(path, position)
            with pytest.raises(DamagedFileError, match=str(checkpoint)):
                check_checkpoint(checkpoint, out, RESUMABLE_CHANGES)
            flip(path, position)  # back
    check_checkpoint(checkpoint, out, RESUMABLE_CHANGES)


def test_a_flipped_byte_falls_back_to_the_previous_checkpoint_and_loses_nothing(
        tmp_path, options_runs, capsys):
    reference, stopped = options_runs
    out = copy_run(stopped, tmp_path)
    target = out / "checkpoint" / "adapter" / "skills.npz"
    flip(target, target.stat().st_size // 2)
    prepare_run(None, resume=str(out), show_progress=True).run(resume=True)
    err = capsys.readouterr().err
    assert f"cannot resume from {out / 'checkpoint'}: {target}: its sha256 differs" in err
    assert f"resumed from {out / 'checkpoint.old'} (iteration 1)" in err
    assert logs(out) == logs(reference)


def test_flipped_bytes_in_both_checkpoints_are_refused_naming_the_files(tmp_path, options_runs):
    out = copy_run(options_runs[1], tmp_path)
    for name in ("checkpoint", "checkpoint.old"):
        flip(out / name / "runner_state.json", 10)
    with pytest.raises(RunError) as info:
        resume(out)
    text = str(info.value)
    assert "no loadable checkpoint" in text
    for name in ("checkpoint", "checkpoint.old"):
        assert f"{out / name / 'runner_state.json'}: its sha256 differs" in text


def test_an_edited_spec_is_refused_naming_the_field_and_a_longer_budget_is_not(
        tmp_path, options_runs):
    out = copy_run(options_runs[1], tmp_path)
    spec = out / "spec.yaml"
    original = spec.read_text()
    data = yaml.safe_load(original)
    data["detector"]["min_count"] = 50
    spec.write_text(yaml.safe_dump(data, sort_keys=False))
    with pytest.raises(CheckpointRefused) as info:
        resume(out)
    message = str(info.value)
    assert message.startswith(f"{spec}: detector.min_count: 2 in the checkpoint, 50 in spec.yaml")
    assert "\n" not in message and "budget.iterations and checkpoint_every" in message
    assert len((out / "metrics.csv").read_text().splitlines()) == 3  # nothing ran

    spec.write_text("# a comment changes the bytes, not the spec\n" + original)
    set_budget(out, 3)  # reformats the file too
    run = prepare_run(None, resume=str(out), show_progress=False)
    try:
        run.load_checkpoint()
    finally:
        unlock_run_dir(out)
    assert run.state.next_iteration == 2


# -- resume gives the logs of an uninterrupted run, for each adapter -----------------------------


@pytest.mark.slow  # trains end to end, several seconds
@pytest.mark.parametrize("adapter", ["option_critic", "hippo"])
def test_a_resumed_run_has_the_logs_of_an_uninterrupted_one(tmp_path, adapter):
    spec = spec_for(tmp_path, adapter)
    reference = start(spec, tmp_path / "reference", 3)
    stopped = start(spec, tmp_path / "stopped", 2)
    set_budget(stopped, 3)
    resume(stopped)
    rows, events = logs(stopped)
    assert len(rows) == 4 and any(e["event"] == "skill_added" for e in events)
    assert (rows, events) == logs(reference)


def test_the_options_adapter_resumes_to_the_logs_of_an_uninterrupted_run(tmp_path, options_runs):
    reference, stopped = options_runs
    out = copy_run(stopped, tmp_path)
    resume(out)
    assert logs(out) == logs(reference)


# -- the earlier format of option-critic and HiPPO -----------------------------------------------


def test_option_critic_and_hippo_read_their_earlier_pickled_checkpoints_when_trusted(tmp_path):
    """``load_pickled`` (what convert-checkpoint calls) reads the file the earlier save wrote;
    ``load`` refuses it, naming convert-checkpoint; saved again and loaded, training goes on as
    without the checkpoint."""
    from test_hierarchical_vec_env import Duration, Move
    from test_hippo import WalkRight, make
    from test_option_critic import candidate, make_adapter

    from asa_plugin.contracts.protocols import TrainedSkill
    from asa_plugin.integration.integrators import RandomIntegrator, SubpathAvgIntegrator

    oc = make_adapter(seed=5)
    oc.train_iteration()
    oc.add_skill(TrainedSkill(skill=Move(1, Duration(1), "east1")), SubpathAvgIntegrator(),
                 candidate())
    earlier = {"format": 1, "n_base_skills": oc.n_skills - 1, "added_skills": oc.added_skills,
               "net": oc.net.state_dict(), "optimizer": oc.optimizer.state_dict(),
               "normalizer": None if oc.normalizer is None else oc.normalizer.state_dict(),
               "vec_env": oc.vec_env.state_dict(), "rng": oc.rng.bit_generator.state,
               "iteration": oc.iteration, "batch_n_skills": oc._batch_n_skills}
    hi = make(seed=2)
    hi.train_iteration()
    hi.add_skill(TrainedSkill(WalkRight()), RandomIntegrator(), None)
    named = hi._named_parameters()
    names = {id(v): k for k, v in named.items()}
    hippo_earlier = {
        "params": hi.params.model_dump(), "seed": hi.seed,
        "steps_per_iteration": hi.steps_per_iteration, "n_skills": hi.n_skills,
        "iteration": hi.iteration, "total_low_level_steps": hi.total_low_level_steps,
        "parameters": {k: v.detach().clone() for k, v in named.items()},
        "optimizer": hi.optimizer.state_dict(),
        "optimizer_order": [names[id(q)] for g in hi.optimizer.param_groups for q in g["params"]],
        "added_skills": hi.added_skills, "rng": hi.rng.bit_generator.state,
        "sample_rng": hi.sample_rng.bit_generator.state,
        "carry": hi.sampling.carry(),  # the sampler's carried state, env states included
        "last_batch": hi._last_batch}
    for adapter, fresh, payload, name in ((oc, lambda: make_adapter(seed=5), earlier,
                                           "option_critic.pt"),
                                          (hi, lambda: make(seed=2), hippo_earlier,
                                           "hippo_adapter.pt")):
        old = tmp_path / f"old_{name}"
        old.mkdir()
        torch.save(payload, old / name)
        with pytest.raises(FileNotFoundError, match="asa convert-checkpoint --trust"):
            fresh().load(old)
        converted = fresh()
        converted.load_pickled(old)
        new = tmp_path / f"new_{name}"
        converted.save(new)
        assert not list(new.glob("*.pkl"))
        loaded = fresh()
        loaded.load(new)
        expected = untimed([adapter.train_iteration() for _ in range(2)])
        assert_same_metrics(untimed([loaded.train_iteration() for _ in range(2)]), expected)


def test_a_state_naming_a_module_of_the_flat_core_still_loads():
    """Checkpoints written before the core's subpackages name the old modules
    (``asa_plugin.training.stop_functions``, ``asa_plugin.contracts.records``, ...); they load as before."""
    from asa_plugin.contracts.records import Candidate
    from asa_plugin.storage.plain_state import dumps, loads
    from asa_plugin.training.stop_functions import FixedDuration

    candidate = Candidate(skills=(1, 2), count=1, null_count=0.5, f_score=2.0,
                          start_observations=np.zeros((1, 2)), end_observations=np.ones((1, 2)))
    state = {"stop": FixedDuration(3), "candidate": candidate}
    text = dumps(state)
    for new, old in [("asa_plugin.training.stop_functions", "asa_plugin.training.stop_functions"),
                     ("asa_plugin.contracts.records", "asa_plugin.contracts.records")]:
        assert new + ":" in text
        text = text.replace(new + ":", old + ":")
    back = loads(text)
    assert type(back["stop"]) is FixedDuration and back["stop"].n == 3
    assert type(back["candidate"]) is Candidate and back["candidate"].skills == (1, 2)


def test_small_arrays_go_into_the_json_and_large_ones_into_the_npz(tmp_path):
    from asa_plugin.storage.plain_data import INLINE_BYTES
    from asa_plugin.storage.plain_state import read_state, write_state

    small = [np.arange(9, dtype=np.float64) + i for i in range(500)]  # 72 bytes each
    large = np.random.default_rng(0).normal(size=INLINE_BYTES)  # 8 x INLINE_BYTES bytes
    state = {"steps": small, "weights": large, "flags": np.array([True, False])}
    path = tmp_path / "state.npz"
    write_state(path, state)
    with zipfile.ZipFile(path) as archive:
        assert sorted(archive.namelist()) == ["a0.npy", "state.json.npy"]  # one zip member
    back = read_state(path)
    assert all(a.dtype == b.dtype and np.array_equal(a, b) for a, b in zip(back["steps"], small))
    assert len(back["steps"]) == 500 and np.array_equal(back["weights"], large)
    assert back["flags"].dtype == bool and back["flags"].tolist() == [True, False]
    back["steps"][0][0] = -1.0  # a copy the caller may write to
    assert small[0][0] == 0.0
