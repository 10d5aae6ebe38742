"""Bad plugin or env output, damaged run logs and resource faults: each ends in one clear error
naming its cause (the plugin or env, the file), or in a resume that loses nothing.

* An env's NaN observations or NaN/inf rewards, a skill reward's NaN / wrong shape / wrong type,
  an integrator's NaN / wrong shape / wrong type, a detector's NaN f-score: a
  :class:`~asa_plugin.plugins.registry.PluginError` naming the plugin that returned the value, the
  value, and no checkpoint of NaN weights; ``events.jsonl`` stays strict JSON.
* ``metrics.csv`` or ``events.jsonl`` zeroed, deleted, truncated or turned into binary garbage:
  the resume rebuilds it from the checkpoint's copy, or refuses naming the files; a log is
  never silently shortened.
* Disk full, read-only file system, no rights, out of memory (simulated where they happen:
  the write, the directory, the allocation): one line on stderr, exit status 1, no traceback,
  the last checkpoint intact and the run resumable to the uninterrupted run's rows.

The components are tiny third-party plugins registered through the plugin manager, wrapping the
bundled Coin-gatherer pieces; runs take a few iterations of a few steps.
"""

from __future__ import annotations

import builtins
import csv
import errno
import io
import json
import os
import shutil
from pathlib import Path
from typing import Literal

import numpy as np
import pytest
import torch
from pydantic import BaseModel, ConfigDict

from asa_plugin import cli
from asa_plugin.contracts.records import Candidate
from asa_plugin.envs.coin_gatherer import CoinGathererVectorEnv
from asa_plugin.envs.coin_gatherer_params import CoinGathererSuiteParams
from asa_plugin.envs.coin_gatherer_suite import CoinGathererSuite
from asa_plugin.integration.integrators import StartObsAvgIntegrator
from asa_plugin.plugins.hookspecs import hookimpl
from asa_plugin.plugins.registry import PluginError, get_plugin_manager, reset_registry
from asa_plugin.run.failures import RunError
from asa_plugin.run.prepare import prepare_run
from asa_plugin.storage.files import unlock_run_dir
from asa_plugin.training.rewards import HypercubeReward

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SPEC = EXAMPLES / "coin_gatherer.yaml"
#: a few high-level steps per iteration, a checkpoint after each, no skill unless asked
TINY = ["iterations=3", "steps_per_iteration=20", "adapter.num_envs=4", "adapter.horizon=5",
        "checkpoint_every=1", "decision_rule.kind=never"]
#: a skill trained at iteration 0 with the smallest budget (for the skill reward)
TRAIN_AT_0 = ["decision_rule.kind=manual", "decision_rule.iterations=[0]", "detector.min_count=2",
              "detector.min_f_score=0", "skill_training.iterations=1",
              "skill_training.steps_per_iteration=32", "skill_training.num_envs=2",
              "skill_training.horizon=16", "skill_training.warm_start=none"]


def strict_json(text: str) -> list[dict]:
    """Every line of ``events.jsonl`` parsed as strict JSON (NaN / Infinity refused)."""
    def refuse(name):
        raise ValueError(f"not JSON: {name}")

    return [json.loads(line, parse_constant=refuse) for line in text.splitlines() if line.strip()]


# -- the faulty components: third-party plugins ----------------------------------------------


class FaultyVectorEnv(CoinGathererVectorEnv):
    """Coin-gatherer copies that turn bad after ``after`` calls of step / observations / a
    skill's compiled run: copy 1 gets a NaN observation, or a NaN / inf reward."""

    def __init__(self, num_envs, seed=None, fault="nan_observation", after=0):
        self.fault, self.after, self.calls = fault, after, 0
        super().__init__(num_envs, seed)

    def _bad(self) -> bool:
        self.calls += 1
        return self.calls > self.after

    def _poison_obs(self, obs):
        if self.fault == "nan_observation" and self._bad() and len(obs) > 1:
            obs = obs.copy()
            obs[1, 0] = np.nan
        return obs

    def observations(self):
        return self._poison_obs(super().observations())

    def step(self, actions, mask=None):
        obs, rewards, terminated = super().step(actions, mask)
        obs = self._poison_obs(obs)
        if self.fault in ("nan_reward", "inf_reward") and self._bad():
            rewards = rewards.copy()
            rewards[1] = np.nan if self.fault == "nan_reward" else np.inf
        return obs, rewards, terminated

    def _run(self, slots, *args):
        steps, rewards, terminated = super()._run(slots, *args)
        if self.fault in ("nan_reward", "inf_reward") and self._bad():
            rewards[:] = np.nan if self.fault == "nan_reward" else np.inf
        return steps, rewards, terminated


class FaultyEnvParams(CoinGathererSuiteParams):
    fault: Literal["nan_observation", "nan_reward", "inf_reward"] = "nan_observation"
    after: int = 0


class FaultySuite(CoinGathererSuite):
    """Coin-gatherer whose vector env turns bad (see :class:`FaultyVectorEnv`)."""

    def __init__(self, fault="nan_observation", after=0, **params):
        super().__init__(**params)
        self.fault, self.after = fault, after

    def make_vector_env(self, num_envs, seed=None):
        return FaultyVectorEnv(num_envs, seed, self.fault, self.after)

    def reference_skills(self):
        skills = super().reference_skills()
        return {**skills, "nan_net": NanNetSkill(skills["ideal"])}


class NanNetSkill:
    """A skill that acts like ``inner`` but carries a network with a NaN weight (as a trained
    skill whose training diverged would)."""

    def __init__(self, inner):
        self.inner = inner
        self.net = torch.nn.Linear(2, 2)
        with torch.no_grad():
            self.net.weight[0, 0] = float("nan")

    def __getattr__(self, name):
        return getattr(self.__dict__["inner"], name)


class FaultyRewardParams(BaseModel):
    model_config = ConfigDict(extra="forbid")
    fault: Literal["nan", "wrong_shape", "wrong_type"]


class FaultyReward:
    """The hypercube reward, spoiled: a NaN reward, one reward too many, or a string."""

    def __init__(self, fault):
        self.fault, self.inner = fault, HypercubeReward(eps=0.1)

    def __call__(self, prev_observations, observations, targets, normalizer):
        rewards, success = self.inner(prev_observations, observations, targets, normalizer)
        if self.fault == "nan":
            rewards = np.asarray(rewards, dtype=np.float64).copy()
            rewards[-1] = np.nan
        elif self.fault == "wrong_shape":
            rewards = np.zeros(len(rewards) + 1)
        else:
            return "1.0", success
        return rewards, success


class FaultyIntegratorParams(BaseModel):
    model_config = ConfigDict(extra="forbid")
    fault: Literal["nan_row", "nan_old_row", "wrong_shape", "wrong_type"]


class FaultyIntegrator(StartObsAvgIntegrator):
    """``start_obs_avg``, spoiled: a NaN new row, a NaN in an old row, a row too few, numpy."""

    def __init__(self, fault):
        super().__init__()
        self.fault = fault

    def __call__(self, weight, bias, context):
        weight, bias = super().__call__(weight, bias, context)
        if self.fault == "nan_row":
            weight = weight.clone()
            weight[-1, 0] = float("nan")
        elif self.fault == "nan_old_row":
            weight = weight.clone()
            weight[0, 0] = float("nan")
        elif self.fault == "wrong_shape":
            weight = weight[:-1]
        else:
            return weight.numpy(), bias
        return weight, bias


class NanDetectorParams(BaseModel):
    model_config = ConfigDict(extra="forbid")
    at_iteration: int = 1


class NanDetector:
    """A detector whose f-score is C / C_H with C_H = 0: NaN, from iteration ``at_iteration``."""

    def __init__(self, at_iteration=1):
        self.at_iteration, self.calls = at_iteration, 0

    def detect(self, batch):
        self.calls += 1
        if self.calls <= self.at_iteration:
            return []
        obs = batch.all_observations()[:2]
        return [Candidate(skills=(0, 1), count=0, null_count=0.0, f_score=float("nan"),
                          start_observations=obs, end_observations=obs)]


class FaultyPlugin:
    @hookimpl
    def asa_register_envs(self, register):
        register("test/FaultyCoin-v0", FaultySuite, params=FaultyEnvParams)

    @hookimpl
    def asa_register_rewards(self, register):
        register("faulty", FaultyReward, params=FaultyRewardParams)

    @hookimpl
    def asa_register_integrators(self, register):
        register("faulty", FaultyIntegrator, params=FaultyIntegratorParams)

    @hookimpl
    def asa_register_detectors(self, register):
        register("nan_f_score", NanDetector, params=NanDetectorParams)


@pytest.fixture()
def faulty_plugin():
    reset_registry()
    get_plugin_manager().register(FaultyPlugin(), name="faulty-plugin")
    yield
    reset_registry()


def start(out: Path, *extra: str, budget=TINY):
    return prepare_run(SPEC, out=str(out), budget=[*budget, *extra], show_progress=False)


# -- bad plugin and env output ---------------------------------------------------------------


@pytest.mark.parametrize("fault, compiled, value", [
    ("nan_observation", True, ("observations() after a skill's run, returned observations "
                               "with a non-finite value: copy 1, dimension 0 is nan")),
    ("nan_observation", False, ("step(actions, mask), returned observations with a non-finite "
                                "value: copy 1, dimension 0 is nan")),
    ("nan_reward", True, "returned rewards with a non-finite value: copy 0 is nan"),
    ("nan_reward", False, "returned rewards with a non-finite value: copy 1 is nan"),
    ("inf_reward", True, "returned rewards with a non-finite value: copy 0 is inf")])
def test_an_envs_non_finite_output_is_refused_naming_the_env(tmp_path, faulty_plugin, fault,
                                                             compiled, value):
    """Whether a skill runs to its end in one call (compiled) or step by step."""
    run = start(tmp_path / "run", "env.kind=test/FaultyCoin-v0", f"env.fault={fault}",
                "env.after=5", f"adapter.compiled_skills={str(compiled).lower()}")
    with pytest.raises(PluginError) as info:
        run.run()
    message = str(info.value)
    assert message.startswith("env 'test/FaultyCoin-v0' of plugin 'faulty-plugin'"), message
    assert "the env FaultyVectorEnv (test_reliability_boundary)" in message
    assert value in message and "\n" not in message


@pytest.mark.parametrize("fault, value", [
    ("nan", "returned rewards with a non-finite value: transition 1 is nan"),
    ("wrong_shape", "returned rewards of shape (3,), expected (2,)"),
    ("wrong_type", "returned rewards of dtype <U3 (str)")])
def test_a_skill_rewards_bad_output_is_refused_naming_the_reward(tmp_path, faulty_plugin,
                                                                 fault, value):
    run = start(tmp_path / "run", *TRAIN_AT_0, "reward.kind=faulty", f"reward.fault={fault}")
    with pytest.raises(PluginError) as info:
        run.run()
    message = str(info.value)
    assert message.startswith("reward 'faulty' of plugin 'faulty-plugin'"), message
    assert "the skill reward FaultyReward (test_reliability_boundary)" in message
    assert value in message and "\n" not in message


REFERENCE_AT_1 = ["reference_skill.name=ideal", "reference_skill.at_iteration=1",
                  "detector.min_count=2"]


def finite_checkpoint(out: Path) -> int:
    """The iteration the run's checkpoint resumes at, after checking its weights are finite."""
    from asa_plugin.contracts.boundary import non_finite_parameters

    run = prepare_run(None, resume=str(out), show_progress=False)
    try:
        run.load_checkpoint()
    finally:
        unlock_run_dir(out)  # preparing a resume takes the run's lock; nothing runs here
    assert non_finite_parameters(run.adapter, "adapter") == []
    return run.state.next_iteration


@pytest.mark.parametrize("fault, value", [
    ("nan_row", "returned a new row with 1 non-finite value(s) (nan)"),
    ("nan_old_row", "returned a weight with 1 non-finite value(s) in row 0, an old unit (nan)"),
    ("wrong_shape", "returned a weight of shape (17, 32), expected (18, 32)"),
    ("wrong_type", "returned ndarray as the weight")])
def test_an_integrators_bad_head_is_refused_naming_it_and_never_checkpointed(
        tmp_path, faulty_plugin, fault, value):
    out = tmp_path / "run"
    run = start(out, *REFERENCE_AT_1, "integrator.kind=faulty", f"integrator.fault={fault}")
    with pytest.raises(PluginError) as info:
        run.run()
    message = str(info.value)
    assert message.startswith("integrator 'faulty' of plugin 'faulty-plugin'"), message
    assert "the integrator FaultyIntegrator (test_reliability_boundary)" in message
    assert value in message and "\n" not in message
    assert finite_checkpoint(out) == 1  # the one before the skill, finite: resumable


def test_an_adapter_update_that_diverges_is_stopped_naming_the_adapter(tmp_path):
    """A NaN from the adapter's own update (e.g. too large a step): stopped right after the
    update, not as a torch error about NaN logits in the next sampling; nothing checkpointed."""
    out = tmp_path / "run"
    run = start(out)
    train = run.adapter.train_iteration
    calls = []

    def diverging():
        metrics = train()
        calls.append(1)
        if len(calls) == 2:  # iteration 1's update blew up
            with torch.no_grad():
                next(run.adapter.model.policy.parameters()).view(-1)[0] = float("nan")
        return metrics

    run.adapter.train_iteration = diverging
    with pytest.raises(PluginError) as info:
        run.run()
    message = str(info.value)
    assert message.startswith("adapter 'options' of plugin 'asa_plugin.adapters'"), message
    assert "the update of iteration 1 left non-finite weights, adapter.model.policy parameter " \
           "mlp_extractor.policy_net.0.weight: 1 non-finite value (e.g. nan)" in message
    assert "\n" not in message
    assert finite_checkpoint(out) == 1


def test_a_diverged_update_of_a_head_grown_for_an_added_skill_is_stopped(tmp_path):
    """The check after each update keeps the list of the adapter's networks between
    iterations (their parameters are read anew each time) and finds it again once a skill is
    added: a NaN in the head grown for the skill is caught in the next update."""
    out = tmp_path / "run"
    run = start(out, *REFERENCE_AT_1)
    train = run.adapter.train_iteration
    calls = []

    def diverging():
        metrics = train()
        calls.append(1)
        if len(calls) == 3:  # iteration 2, the first update with the skill added at 1
            with torch.no_grad():
                run.adapter.model.policy.action_net.weight[-1, 0] = float("nan")
        return metrics

    run.adapter.train_iteration = diverging
    with pytest.raises(PluginError) as info:
        run.run()
    message = str(info.value)
    assert "the update of iteration 2 left non-finite weights, adapter.model.policy parameter " \
           "action_net.weight: 1 non-finite value (e.g. nan)" in message, message


def test_non_finite_weights_are_never_checkpointed_and_the_last_checkpoint_is_kept(
        tmp_path, faulty_plugin):
    """A skill whose network holds a NaN, added at iteration 1: no checkpoint of iteration 2."""
    out = tmp_path / "run"
    run = start(out, "env.kind=test/FaultyCoin-v0", "env.after=1000000", "detector.min_count=2",
                "reference_skill.name=nan_net", "reference_skill.at_iteration=1")
    with pytest.raises(RunError) as info:
        run.run()
    message = str(info.value)
    assert "not checkpointing iteration 2: the adapter 'options' has non-finite weights, " \
           "adapter.added_skills[0].net parameter weight: 1 non-finite value (e.g. nan)" in message
    assert "\n" not in message
    assert finite_checkpoint(out) == 1


def test_the_weight_check_names_a_dict_key_by_its_type_not_by_printing_it():
    """An optimizer's state is keyed by parameters: the path names such a key by its type (the
    check runs after every update; printing every key's values took 0.25 s on HiPPO)."""
    from asa_plugin.contracts.boundary import non_finite_parameters

    class Holder:
        pass

    holder = Holder()
    key = torch.nn.Parameter(torch.zeros(100_000))
    holder.state = {key: {"shadow": torch.nn.Parameter(torch.tensor([0.0, float("nan")]))}}
    assert non_finite_parameters(holder, "x") == [
        "x.state[<Parameter>]['shadow'] (a parameter): 1 non-finite value (e.g. nan)"]


def test_a_detectors_nan_f_score_is_refused_naming_it_and_events_stay_strict_json(
        tmp_path, faulty_plugin):
    out = tmp_path / "run"
    run = start(out, "detector.kind=nan_f_score", "detector.at_iteration=1")
    with pytest.raises(PluginError) as info:
        run.run()
    message = str(info.value)
    assert message.startswith("detector 'nan_f_score' of plugin 'faulty-plugin'"), message
    assert "returned candidate 0 (skills [0, 1]) with f_score nan" in message
    events = strict_json((out / "events.jsonl").read_text())
    assert [(e["event"], e["iteration"]) for e in events] == [("candidates", 0)]


def test_an_event_with_a_non_finite_number_is_refused_naming_the_entry(tmp_path):
    """JSON has no NaN: an event holding one (e.g. a skill factory's curve) is not written."""
    from asa_plugin.run.logs import LogError, event_line

    path = tmp_path / "events.jsonl"
    record = {"event": "skill_added", "iteration": 3,
              "curve": [{"loss": 0.5}, {"loss": np.float32("inf")}]}
    with pytest.raises(LogError) as info:
        event_line(path, record)
    assert "the 'skill_added' event of iteration 3 holds a non-finite number (curve[1].loss = " \
           "inf)" in str(info.value)
    assert strict_json(event_line(path, {"event": "x", "iteration": 0, "f": np.float64(0.5)}))


# -- damaged metrics.csv and events.jsonl ------------------------------------------------------

#: checkpoints after iterations 2 (checkpoint.old) and 4 (checkpoint), a reference skill added
#: at iteration 1 (a skill_added event), candidates in every iteration's events
LOGGED = ["iterations=6", "steps_per_iteration=20", "adapter.num_envs=4", "adapter.horizon=5",
          "checkpoint_every=2", "decision_rule.kind=never", "detector.min_count=2",
          "reference_skill.name=ideal", "reference_skill.at_iteration=1"]


def rows(path: Path) -> list[list[str]]:
    """metrics.csv without its wall-time column (the only one that differs between runs)."""
    with open(path, newline="") as f:
        return [r[:-1] for r in csv.reader(f)]


@pytest.fixture(scope="module")
def logged_reference(tmp_path_factory):
    """The uninterrupted run, and the same run stopped after 4 of its 6 iterations."""
    root = tmp_path_factory.mktemp("logged")
    prepare_run(SPEC, out=str(root / "whole"), budget=LOGGED, show_progress=False).run()
    budget = [b for b in LOGGED if not b.startswith("iterations=")] + ["iterations=4"]
    prepare_run(SPEC, out=str(root / "stopped"), budget=budget, show_progress=False).run()
    return root / "whole", root / "stopped"


@pytest.fixture()
def stopped(tmp_path, logged_reference):
    """A copy of the run stopped after iteration 4, to damage."""
    out = tmp_path / "run"
    shutil.copytree(logged_reference[1], out)
    return out


def resume(out: Path) -> None:
    prepare_run(None, resume=str(out), budget=["iterations=6"], show_progress=True).run(True)


GARBAGE = bytes(range(256)) * 3  # binary: not UTF-8, not CSV, not JSON


def damage(path: Path, how: str) -> None:
    data = path.read_bytes()
    if how == "deleted":
        path.unlink()
    else:
        path.write_bytes({"zeroed": b"", "truncated": data[: len(data) // 2],
                          "garbage": GARBAGE, "edited": data.replace(b"0", b"7", 3)}[how])


HOW = ["zeroed", "deleted", "truncated", "garbage", "edited"]


@pytest.mark.parametrize("how", HOW)
def test_a_damaged_metrics_csv_is_rebuilt_from_the_checkpoints_copy(stopped, logged_reference,
                                                                    capsys, how):
    damage(stopped / "metrics.csv", how)
    resume(stopped)
    assert rows(stopped / "metrics.csv") == rows(logged_reference[0] / "metrics.csv")
    err = capsys.readouterr().err
    assert f"{stopped / 'metrics.csv'} " in err
    assert f"rebuilt from {stopped / 'checkpoint' / 'metrics.csv'} (4 rows, the iterations " \
           "before 4)" in err


@pytest.mark.parametrize("how", HOW)
def test_a_damaged_events_jsonl_is_rebuilt_from_the_checkpoints_copy(stopped, logged_reference,
                                                                     capsys, how):
    damage(stopped / "events.jsonl", how)
    resume(stopped)
    events = strict_json((stopped / "events.jsonl").read_text())
    assert events == strict_json((logged_reference[0] / "events.jsonl").read_text())
    assert [e["iteration"] for e in events if e["event"] == "skill_added"] == [1]
    assert f"rebuilt from {stopped / 'checkpoint' / 'events.jsonl'}" in capsys.readouterr().err


def test_a_damaged_log_whose_copy_is_damaged_too_resumes_from_the_older_checkpoint(
        stopped, logged_reference, capsys):
    damage(stopped / "metrics.csv", "zeroed")
    damage(stopped / "checkpoint" / "metrics.csv", "truncated")
    resume(stopped)  # from checkpoint.old (iteration 2): iterations 2-5 are done again
    assert rows(stopped / "metrics.csv") == rows(logged_reference[0] / "metrics.csv")
    err = capsys.readouterr().err
    assert f"cannot resume from {stopped / 'checkpoint'}: " in err
    assert f"{stopped / 'checkpoint' / 'metrics.csv'}" in err  # the damaged copy, named
    assert f"rebuilt from {stopped / 'checkpoint.old' / 'metrics.csv'} (2 rows" in err


@pytest.mark.parametrize("log", ["metrics.csv", "events.jsonl"])
def test_a_damaged_log_no_checkpoint_can_restore_is_refused_and_left_as_it_is(stopped, capsys,
                                                                             log):
    damage(stopped / log, "truncated")
    for checkpoint in ("checkpoint", "checkpoint.old"):
        damage(stopped / checkpoint / log, "garbage")
    before = (stopped / log).read_bytes()
    assert cli.main(["run", "--resume", str(stopped), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"asa run: error: {stopped}: no loadable checkpoint:")
    assert "Traceback" not in err
    for checkpoint in ("checkpoint", "checkpoint.old"):
        assert f"\n  {stopped / checkpoint}: " in err and f"{stopped / checkpoint / log}" in err
    assert (stopped / log).read_bytes() == before  # not shortened, not rebuilt from anything


def test_binary_garbage_in_metrics_csv_without_a_copy_is_refused_in_one_line(stopped):
    """A checkpoint that keeps no copy of the logs (one converted from the format before
    copies were kept): a metrics.csv of binary garbage is refused naming the file and byte."""
    from asa_plugin.run.logs import LogError, truncate_logs

    (stopped / "metrics.csv").write_bytes(GARBAGE)
    with pytest.raises(LogError) as info:
        truncate_logs(stopped, 4, checkpoint=stopped / "checkpoint")
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{stopped / 'metrics.csv'}: not text (byte 0x80 at byte 129 is "
                              f"not UTF-8): the file is damaged, and the checkpoint "
                              f"{stopped / 'checkpoint'} keeps no copy of it")
    assert (stopped / "metrics.csv").read_bytes() == GARBAGE


def test_a_row_cut_short_without_a_copy_is_dropped_not_kept_with_empty_fields(stopped):
    from asa_plugin.run.logs import truncate_logs

    data = (stopped / "metrics.csv").read_bytes()
    (stopped / "metrics.csv").write_bytes(data[: data.rindex(b",", 0, len(data) - 30)])
    reported = []
    truncate_logs(stopped, 4, reported.append)
    assert reported == [f"{stopped / 'metrics.csv'}:5: damaged line dropped"]
    assert rows(stopped / "metrics.csv") == rows(stopped / "checkpoint" / "metrics.csv")[:4]


# -- resource faults: disk full, read-only, no rights, out of memory ---------------------------


def asa_run(out: Path, *extra: str) -> int:
    return cli.main(["run", str(SPEC), "--out", str(out), "--quiet", "--set", *LOGGED, *extra])


def one_error_line(err: str, command: str = "run") -> str:
    """The single line ``asa`` printed on stderr, checked to be one line without traceback."""
    assert err.count("\n") == 1 and err.startswith(f"asa {command}: error: "), err
    assert "Traceback" not in err
    return err[len(f"asa {command}: error: "):].rstrip("\n")


def leftovers(out: Path) -> list[str]:
    """Temporary files of atomic writes, and checkpoints marked complete but not in place."""
    return sorted(p.name for p in out.rglob("*") if p.name.endswith(".tmp") and p.is_file()) + \
        (["checkpoint.tmp/COMPLETE"] if (out / "checkpoint.tmp" / "COMPLETE").exists() else [])


class FullDisk:
    """``open`` (``builtins.open``, ``io.open``: ``Path.open`` too): the ``n``-th append to a
    file called ``name`` writes half of what it is given, then fails as a full disk does
    (ENOSPC, no file name: ``write`` does not know it); every other open is the real one."""

    def __init__(self, name: str, n: int):
        self.name, self.n, self.seen, self.real_open = name, n, 0, io.open

    def __call__(self, file, mode="r", *args, **kwargs):
        f = self.real_open(file, mode, *args, **kwargs)
        if isinstance(file, (str, os.PathLike)) and Path(file).name == self.name and "a" in mode:
            self.seen += 1
            if self.seen == self.n:
                real_write = f.write

                def write(text):
                    real_write(text[: len(text) // 2])
                    f.flush()
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

                f.write = write
        return f


@pytest.mark.parametrize("log", ["metrics.csv", "events.jsonl"])
def test_a_full_disk_ends_in_one_line_and_the_run_resumes_losing_nothing(
        tmp_path, logged_reference, monkeypatch, capsys, log):
    out = tmp_path / "run"
    full = FullDisk(log, 4)  # the append of iteration 3
    monkeypatch.setattr(builtins, "open", full)
    monkeypatch.setattr(io, "open", full)
    assert asa_run(out) == 1
    message = one_error_line(capsys.readouterr().err)
    assert message == (f"{out / log}: No space left on device (ENOSPC); free space on its file "
                       "system (or write elsewhere, e.g. --out DIR), then run the command again "
                       "(a run continues from its last checkpoint with `asa run --resume DIR`)")
    assert leftovers(out) == []
    monkeypatch.undo()  # space freed
    resume(out)  # the half-written line is dropped, iterations 2-5 are done again
    assert rows(out / "metrics.csv") == rows(logged_reference[0] / "metrics.csv")
    assert strict_json((out / "events.jsonl").read_text()) == \
        strict_json((logged_reference[0] / "events.jsonl").read_text())


def test_a_read_only_file_system_while_checkpointing_keeps_the_last_checkpoint(
        tmp_path, logged_reference, monkeypatch, capsys):
    from asa_plugin.adapters.options import OptionsAdapter

    out = tmp_path / "run"
    save, calls = OptionsAdapter.save, []

    def save_on_read_only(self, directory):
        calls.append(directory)
        if len(calls) == 2:  # the checkpoint of iteration 4: half written, then refused
            Path(directory).mkdir(parents=True, exist_ok=True)
            (Path(directory) / "model.zip").write_bytes(b"PK\x03\x04 cut short")
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(Path(directory) / "x.pt"))
        return save(self, directory)

    monkeypatch.setattr(OptionsAdapter, "save", save_on_read_only)
    assert asa_run(out) == 1
    message = one_error_line(capsys.readouterr().err)
    assert message.startswith(f"{out / 'checkpoint.tmp' / 'adapter' / 'x.pt'}: Read-only file "
                              "system (EROFS); write to a writable file system instead")
    assert leftovers(out) == []
    monkeypatch.undo()
    resume(out)  # from the checkpoint of iteration 2, which the failed one did not touch
    assert rows(out / "metrics.csv") == rows(logged_reference[0] / "metrics.csv")


def test_no_rights_to_the_output_directory_ends_in_one_line_writing_nothing(
        tmp_path, monkeypatch, capsys):
    parent = tmp_path / "shared"
    parent.mkdir()
    out = parent / "run"
    if os.geteuid() != 0:
        parent.chmod(0o500)  # a real EACCES: no write right to the parent
    else:  # root may write anywhere: the refusal is simulated where the folder is made
        mkdir = Path.mkdir

        def refused(self, *args, **kwargs):
            if self == out:
                raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(self))
            return mkdir(self, *args, **kwargs)

        monkeypatch.setattr(Path, "mkdir", refused)
    try:
        assert asa_run(out) == 1
    finally:
        parent.chmod(0o700)
    message = one_error_line(capsys.readouterr().err)
    assert message.startswith(f"{out}: Permission denied (EACCES); give yourself the rights to "
                              "that path, or write elsewhere (e.g. --out DIR)")
    assert list(parent.iterdir()) == []


@pytest.mark.parametrize("allocation", ["python", "numpy"])
def test_out_of_memory_in_a_run_ends_in_one_line_and_the_run_resumes(
        tmp_path, logged_reference, monkeypatch, capsys, allocation):
    """A bare MemoryError (Python's), or numpy's, which says what it could not allocate."""
    from asa_plugin.adapters.options import OptionsAdapter

    out = tmp_path / "run"
    train, calls = OptionsAdapter.train_iteration, []

    def train_out_of_memory(self):
        calls.append(1)
        if len(calls) == 4:
            if allocation == "numpy":
                np.empty((2**30, 2**20))  # 8 PiB
            raise MemoryError()
        return train(self)

    monkeypatch.setattr(OptionsAdapter, "train_iteration", train_out_of_memory)
    assert asa_run(out) == 1
    message = one_error_line(capsys.readouterr().err)
    detail = "MemoryError" if allocation == "python" else \
        "Unable to allocate 8.00 PiB for an array with shape (1073741824, 1048576) and data " \
        "type float64"
    assert message.startswith(f"out of memory ({detail}); the process needs more memory")
    monkeypatch.undo()
    resume(out)
    assert rows(out / "metrics.csv") == rows(logged_reference[0] / "metrics.csv")


def test_out_of_memory_in_asa_detect_ends_in_one_line_naming_the_file(tmp_path, monkeypatch,
                                                                      capsys):
    import asa_plugin.detection.candidates

    def out_of_memory(*args, **kwargs):
        raise MemoryError()

    monkeypatch.setattr(asa_plugin.detection.candidates, "detect", out_of_memory)
    path = asa_plugin.detection.trajectory_files.sample_trajectories_path()
    assert cli.main(["detect", str(path)]) == 1
    message = one_error_line(capsys.readouterr().err, "detect")
    assert message.startswith(f"{path}: out of memory reading the trajectories and detecting in "
                              "them")


def test_a_failed_write_names_its_file_and_a_failed_cleanup_does_not_hide_it(tmp_path,
                                                                             monkeypatch):
    """Disk full while writing, then the temporary file cannot be removed (read-only now):
    the error is the first one, naming the target; the target keeps its content."""
    from asa_plugin.storage.files import atomic_path

    target = tmp_path / "timings.json"
    target.write_text("before\n")
    def read_only_unlink(self, missing_ok=False):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(self))

    with pytest.raises(OSError) as info, atomic_path(target) as tmp:
        monkeypatch.setattr(Path, "unlink", read_only_unlink)
        tmp.write_text("half")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(target)
    assert target.read_text() == "before\n"


# -- asa detect: a long line read in pieces ----------------------------------------------------

DETECT_CORPUS = Path(__file__).resolve().parent / "bad_inputs" / "detect"
VALID_LINES = [
    '{"skills": [0, 1], "observations": [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]}',
    '{"observations":[[1e-3,-0],[2E+2,7],[-1.5e1,3]],"skills":[2,0]}',  # keys swapped, exponents
    ' { "skills" :\t[ 3 , 4 ,5 ] , "observations" : [ [ 1 ] ,[2],\t[3] , [ 4 ] ] } ',
    '{"skills": [], "observations": [[5.0, 5.0]]}',
    ('{"skills": [1, 0, 1], "observations": [[12345678901234567890, 0.1], [3.4e38, -3.4e38], '
     '[1e-50, 0.30000000000000004], [-0.0, 2]]}'),
]


def parsed_lines(path: Path, long_line: int, monkeypatch) -> list[tuple[list, list]] | str:
    """The file's trajectories read with lines above ``long_line`` characters in pieces, or
    the message that refused it."""
    from asa_plugin.detection import trajectory_files as detection

    monkeypatch.setattr(detection, "LONG_LINE", long_line)
    try:
        return [(t.skills.tolist(), t.observations.tolist())
                for t in detection.iter_trajectories_jsonl(path)]
    except detection.TrajectoryFileError as exc:
        return str(exc)


def test_a_long_line_read_in_pieces_gives_the_same_trajectories_and_refusals(tmp_path,
                                                                             monkeypatch):
    """Every line parsed in pieces (of 1 and 7 characters: pieces end at every row or skill)
    reads to the same arrays, or the same message, as read whole: the bundled sample, lines of
    every JSON form, and every file of the bad-input corpus."""
    valid = tmp_path / "valid.jsonl"
    valid.write_text("\n".join(VALID_LINES[:3]) + "\n")  # lines of one observation size
    other = tmp_path / "other.jsonl"
    other.write_text("\n".join(VALID_LINES[3:]) + "\r\n")
    sample = EXAMPLES.parent / "asa_plugin" / "data" / "sample_trajectories.jsonl"
    files = [sample, valid, other, *sorted(p for p in DETECT_CORPUS.iterdir()
                                           if p.suffix == ".jsonl")]
    for path in files:
        whole = parsed_lines(path, 10**12, monkeypatch)
        for piece in (1, 7):
            assert parsed_lines(path, piece, monkeypatch) == whole, (path.name, piece)
    assert isinstance(parsed_lines(sample, 1, monkeypatch), list)


def test_mutated_long_lines_are_read_in_pieces_exactly_as_whole(monkeypatch):
    """Lines one character away from valid ones (deleted, doubled or replaced by a character
    that matters to JSON): the reader in pieces accepts exactly the lines read whole accepts,
    with the same arrays; what it does not read itself it leaves to the whole-line reader."""
    import random

    from asa_plugin.detection import trajectory_files as detection

    monkeypatch.setattr(detection, "LONG_LINE", 3)
    rng = random.Random(0)
    read_in_pieces = 0
    for _ in range(3000):
        line = rng.choice(VALID_LINES)
        i = rng.randrange(len(line))
        how = rng.randrange(3)
        char = rng.choice('[]{},:"0123456789.-+eE tnaf\\')
        line = line[:i] + (char if how else "") + line[i + (how < 2):]
        try:
            want = detection._parse_line(line, "x", None, None)
        except detection.TrajectoryFileError:
            want = None
        got = detection._parse_long_line(line, None, None)
        if got is None:
            continue
        read_in_pieces += 1
        assert want is not None, line  # never accepts what the whole-line reader refuses
        assert got[0].dtype == want[0].dtype and got[1].dtype == want[1].dtype
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
    assert read_in_pieces > 300  # the mutations that keep a line valid (e.g. a digit changed)


@pytest.mark.slow  # a 3.5 MB file, several seconds
def test_a_single_line_trajectory_file_is_read_in_about_the_memory_of_its_text(tmp_path):
    """One trajectory of 100,000 steps on one line (3.5 MB): the reader holds the line's text
    and the arrays, not a Python float per number (which took 14 times the file)."""
    import tracemalloc

    from asa_plugin.detection.trajectory_files import load_trajectories_jsonl

    rng = np.random.default_rng(0)
    n = 100_000
    skills = rng.integers(10, size=n)
    rows = np.round(rng.random((n + 1, 2)) * 2, 4).tolist()
    path = tmp_path / "one.jsonl"
    path.write_text(json.dumps({"skills": skills.tolist(), "observations": rows}) + "\n")
    size = path.stat().st_size
    tracemalloc.start()
    try:
        [trajectory] = load_trajectories_jsonl(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    np.testing.assert_array_equal(trajectory.skills, skills)
    np.testing.assert_array_equal(trajectory.observations, np.array(rows, dtype=np.float32))
    assert peak < 4 * size, f"peak {peak / size:.1f} x the file"
