"""The checkers of every role (asa_plugin.checks.training, the stricter check_adapter) and
``asa check``: each passes the bundled components and catches a broken one, naming the member."""

from __future__ import annotations

import contextlib
import re
import warnings
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest
import torch
import yaml
from test_options_adapter import ToySuite

from asa_plugin.adapters.options import OptionsAdapter
from asa_plugin.checks.adapter import check_adapter
from asa_plugin.checks.detection import check_decision_rule, check_detector, planted_batch
from asa_plugin.checks.integration import check_integrator
from asa_plugin.checks.training import check_reward, check_skill_factory, check_stop_function
from asa_plugin.contracts.checking import (
    FAILED,
    NOT_APPLICABLE,
    NOT_RUN,
    PASSED,
    CheckWarning,
    ContractError,
)
from asa_plugin.contracts.protocols import StopFunctionContext, TrainedSkill
from asa_plugin.contracts.records import Batch, Candidate
from asa_plugin.detection.candidates import detect
from asa_plugin.plugins.hookspecs import hookimpl
from asa_plugin.plugins.registry import get_registry
from asa_plugin.training.normalization import RunningNormalizer
from asa_plugin.training.stop_functions import FixedDuration

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def recorded(checker, *args, **kwargs) -> dict[str, str]:
    """Run ``checker`` and return check -> status (a ContractError is let through)."""
    rows: dict[str, str] = {}
    checker(*args, record=lambda check, status, detail: rows.__setitem__(check, status),
            **kwargs)
    return rows


def assert_fails(failed, message, checker, *args, **kwargs) -> dict[str, str]:
    """``checker`` raises a ContractError matching ``message`` and records ``failed`` as
    FAILED; returns what it recorded, check -> status."""
    rows: dict[str, str] = {}
    with pytest.raises(ContractError, match=message):
        checker(*args, record=lambda check, status, detail: rows.__setitem__(check, status),
                **kwargs)
    assert rows[failed] == FAILED
    return rows


def build(role, kind, **params):
    return get_registry().build(role, {"kind": kind, **params})


# ---- adapters ---------------------------------------------------------------------------


class Broken(OptionsAdapter):
    """The options adapter with one promise broken (``breaks`` names which)."""

    breaks = ""

    def collect_batch(self):
        batch = super().collect_batch()
        if self.breaks == "shuffled":  # each trajectory's steps in another order
            for traj in batch.trajectories:
                traj.steps = traj.steps[::-1]
        if self.breaks == "cumulative":  # every batch holds the earlier ones' steps too
            self.all_trajectories = getattr(self, "all_trajectories", []) + batch.trajectories
            return Batch(list(self.all_trajectories), batch.n_skills, batch.iteration)
        return batch

    @contextlib.contextmanager
    def _own_rngs(self):
        if self.breaks != "global rng":
            with super()._own_rngs():
                yield
        else:  # the global generators, not its own
            yield

    def _decide(self, observations, copies):
        actions, extras = super()._decide(observations, copies)
        if self.breaks == "never chosen":  # the sampler never runs an added skill
            actions = np.minimum(actions, len(self.suite.skills()) - 1)
        return actions, extras

    def add_skill(self, trained, integrator, candidate):
        super().add_skill(trained, integrator, candidate)
        if self.breaks == "new optimizer":  # the Adam moments of the old skills lost
            self.policy.optimizer = torch.optim.Adam(self.policy.parameters(), lr=3e-4)

    def retire_skill(self, index):
        if self.breaks != "retire ignored":
            super().retire_skill(index)

    def save(self, directory):
        if self.breaks == "save drops added skills":
            added, self.added_skills = self.added_skills, []
            try:
                super().save(directory)
            finally:
                self.added_skills = added
            return
        super().save(directory)
        if self.breaks == "save forgets its generators":
            from asa_plugin.storage.plain_state import read_state, write_state

            state = read_state(Path(directory) / "state.npz")
            state["rng_states"] = None
            write_state(Path(directory) / "state.npz", state)


class SeedsTheGlobals(Broken):
    """Seeds the global generators when built, then samples from them (``breaks`` is
    ``global rng``): reproducible alone, not when another component reseeds them."""

    breaks = "global rng"

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        torch.manual_seed(self.seed)
        np.random.seed(self.seed)


def broken(breaks):
    def make():
        cls = SeedsTheGlobals if breaks == "global rng" else Broken
        adapter = cls(suite=ToySuite(), seed=0, steps_per_iteration=20, num_envs=4, horizon=5,
                      net_arch=[8, 8], algorithm="ppo", n_epochs=1)
        adapter.breaks = breaks
        return adapter
    return make


def test_the_options_adapter_passes_every_check():
    rows = recorded(check_adapter, broken(""), suite=ToySuite())
    assert rows == dict.fromkeys(rows, PASSED) and len(rows) == 11, rows


@pytest.mark.parametrize("breaks, failed, message", [
    ("shuffled", "trajectories contiguous",
     (r"collect_batch\(\): trajectories\[\d+\] is not contiguous: steps\[1\]\.start_obs is not "
     r"steps\[0\]\.end_obs")),
    ("cumulative", "batches split at iteration boundaries",
     r"collect_batch\(\): the second iteration's trajectories\[0\] holds steps of the first"),
    ("global rng", "no global random generators",
     (r"HRLAdapter: the results depend on the global random generator\(s\) .*torch's "
     r"\(iteration 1: ")),
    ("new optimizer", "optimizer state kept",
     (r"HRLAdapter.add_skill: dropped the optimizer state of adapter.model.policy.optimizer "
     r"\(param group 0, parameter 0, state 'exp_avg'")),
    ("never chosen", "added skill sampled",
     (r"HRLAdapter.add_skill: the added skill \(high-level action 6\) was not chosen once in 3 "
     r"iterations \(60 decisions\)")),
    ("save drops added skills", "save and load keep added skills",
     (r"HRLAdapter.save/load: Broken.load\(\) could not restore what save\(\) wrote after "
     r"add_skill \(ValueError: .*saved with 7 suite skills")),
    ("save forgets its generators", "resume equals an uninterrupted run",
     (r"HRLAdapter.save/load: training on after load\(\) differs from training on without the "
     r"checkpoint \(the iteration after loading: ")),
    ("retire ignored", "retired skill never chosen",
     (r"HRLAdapter.retire_skill: the retired skill \(high-level action 6\) was chosen after "
      r"retire_skill")),
])
def test_a_broken_adapter_is_caught_naming_the_member(breaks, failed, message):
    rows = assert_fails(failed, message, check_adapter, broken(breaks), suite=ToySuite())
    after = list(rows)[list(rows).index(failed) + 1:]
    assert all(rows[c] == NOT_RUN for c in after) and all(
        rows[c] in (PASSED, NOT_APPLICABLE) for c in list(rows)[:list(rows).index(failed)])


class NoSkills(Broken):
    """The options adapter without the optional ``skills`` (as the minimal adapter)."""

    skills = None


def test_an_adapter_without_skills_is_checked_with_the_suite_or_warns():
    def make():
        return NoSkills(suite=ToySuite(), seed=0, steps_per_iteration=20, num_envs=4,
                        horizon=5, net_arch=[8], algorithm="ppo", n_epochs=1)

    assert recorded(check_adapter, make, suite=ToySuite())["added skill sampled"] == PASSED
    with pytest.warns(CheckWarning) as caught:
        rows = recorded(check_adapter, make)
    assert [rows[c] for c in ("add_skill", "optimizer state kept", "added skill sampled")] == \
        [NOT_APPLICABLE] * 3
    assert rows["resume equals an uninterrupted run"] == PASSED
    assert any("'add_skill' not checked: the adapter exposes no `skills` and no suite was given"
               in str(w.message) for w in caught)


# ---- detector ---------------------------------------------------------------------------


class Reversed:
    """The trie's candidates worst first."""

    def detect(self, batch):
        return detect(batch, min_count=5)[::-1]


class ShortestFirst(Reversed):
    """Shortest sequence first, as the plugin page's detector; it says so with rank_key."""

    def detect(self, batch):
        return sorted(detect(batch, min_count=5), key=self.rank_key)

    @staticmethod
    def rank_key(candidate):
        return (candidate.length, -candidate.f_score)


class Damaging(Reversed):
    """One of three faults: a NaN f-score, observations of its own, a batch it edits."""

    def __init__(self, fault):
        self.fault = fault

    def detect(self, batch):
        found = detect(batch, min_count=5)
        if not found:
            return found
        if self.fault == "nan":
            found[1].f_score = float("nan")
        if self.fault == "foreign":
            found[0].end_observations = found[0].end_observations + 0.5
        if self.fault == "edits":
            step = batch.trajectories[0].steps[-1]
            step.skill = (step.skill + 1) % batch.n_skills
        return found


def test_the_trie_and_a_detector_with_its_own_ranking_pass():
    assert set(recorded(check_detector, build("detector", "trie", min_count=20)).values()) == \
        {PASSED}
    assert set(recorded(check_detector, ShortestFirst()).values()) == {PASSED}


@pytest.mark.parametrize("detector, failed, message", [
    (Reversed(), "ranked best first", (r"candidate 1 .* ranks before candidate 0 .* by f-score, "
     r"highest first \(declare rank_key")),
    (Damaging("nan"), "candidates well-formed", (r"candidate 1.f_score is nan; it must be a "
     r"finite number")),
    (Damaging("foreign"), "candidates well-formed", (r"candidate 0.end_observations\[0\] is not an "
     "observation of the batch")),
    (Damaging("edits"), "deterministic, batch unchanged", r"changed the batch it was given"),
])
def test_a_broken_detector_is_caught(detector, failed, message):
    assert_fails(failed, message, check_detector, detector)


def test_a_detector_that_finds_nothing_is_not_passed_silently():
    with pytest.warns(CheckWarning) as caught:
        rows = recorded(check_detector, build("detector", "trie", min_count=10**6))
    assert rows["candidates well-formed"] == rows["ranked best first"] == NOT_APPLICABLE
    assert [str(w.message).split(": ", 1)[1][:60] for w in caught] == [
        f"'{check}' not checked: the detector found no candidate"[:60]
        for check in ("candidates well-formed", "ranked best first")]


def test_the_planted_batch_is_contiguous_and_has_its_sequence_on_top():
    batch = planted_batch()
    assert detect(batch, min_count=20, min_length=3, max_length=3)[0].skills == (1, 2, 3)
    for traj in batch.trajectories:
        assert all(np.array_equal(a.end_obs, b.start_obs) and a.end_state is b.start_state
                   for a, b in zip(traj.steps, traj.steps[1:]))


# ---- decision rule ----------------------------------------------------------------------


@pytest.mark.parametrize("kind, params", [
    ("f_score_jump", {"deadline": 0.25, "max_policy_entropy": 0.5, "max_skills": 2}),
    ("f_score_jump", {"window": 3}), ("threshold", {"min_f_score": 9.0}),
    ("manual", {"iterations": [2, 9]}), ("never", {}),
])
def test_the_builtin_rules_pass(kind, params):
    assert set(recorded(check_decision_rule, lambda: build("decision_rule", kind,
                                                           **params)).values()) == {PASSED}


class Once:
    """Adds the best candidate once from iteration 3 (the plugin page's rule)."""

    def __init__(self, fault=""):
        self.fault, self.done = fault, False

    def decide(self, iteration, candidates, n_added):
        if self.done or iteration < 3 or not candidates:
            return None
        self.done = True
        if self.fault == "copy":
            top = candidates[0]
            return Candidate(top.skills, top.count, top.null_count, top.f_score,
                             top.start_observations, top.end_observations)
        return candidates[0]

    def state_dict(self):
        return {} if self.fault == "forgets" else {"done": self.done}

    def load_state_dict(self, state):
        self.done = bool(state.get("done", False))


class NoState:
    def decide(self, iteration, candidates, n_added):
        return None


@pytest.mark.parametrize("make, failed, message", [
    (lambda: Once("copy"), "decides among the candidates",
     (r"DecisionRule.decide\(iteration 3, 3 candidates, n_added 0\): returned an equal copy of "
     "one of them; it must return one of the candidates it was given")),
    (lambda: Once("forgets"), "state_dict round trip",
     (r"DecisionRule.state_dict: a rule restored from state_dict\(\) after iteration 5 answered "
     r"candidate 0 at iteration 6, the rule that went on None")),
    (NoState, "members", r"DecisionRule.state_dict: NoState has no method state_dict\(\)"),
])
def test_a_broken_rule_is_caught(make, failed, message):
    assert set(recorded(check_decision_rule, Once).values()) == {PASSED}
    assert_fails(failed, message, check_decision_rule, make)


# ---- reward -----------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["hypercube", "l2_threshold", "shaped"])
def test_the_builtin_rewards_pass(kind):
    assert set(recorded(check_reward, build("reward", kind)).values()) == {PASSED}


class Faulty:
    """A hypercube reward with one fault."""

    eps = 0.1

    def __init__(self, fault):
        self.fault = fault

    def __call__(self, prev_observations, observations, targets, normalizer):
        rewards, success = build("reward", "hypercube")(prev_observations, observations,
                                                        targets, normalizer)
        if self.fault == "shape":
            return rewards[:-1], success
        if self.fault == "nan":
            return np.where(success, np.nan, rewards), success
        return rewards, np.zeros_like(success)  # never a success


@pytest.mark.parametrize("fault, message", [
    ("shape", (r"SkillReward.__call__: the skill reward Faulty \(test_checks_roles\) returned "
     r"rewards of shape \(4,\), expected \(5,\)")),
    ("nan", r"returned rewards with a non-finite value: transition 0 is nan"),
    ("never", (r"transition 0 ends exactly on its target \(observations == targets\) but success "
     "is False")),
])
def test_a_broken_reward_is_caught(fault, message):
    with pytest.raises(ContractError, match=message):
        check_reward(Faulty(fault))


# ---- stop function ----------------------------------------------------------------------


def stop_context():
    obs = np.random.default_rng(0).normal(size=(20, 3))
    return StopFunctionContext(obs[:5], RunningNormalizer.fit(obs), skill_cap=30)


@pytest.mark.parametrize("spec", [{"kind": "end_region", "t_max": 12}, {"kind": "fixed_duration"},
                                  {"kind": "any_of", "items": [{"kind": "random_duration"},
                                                               {"kind": "fixed_duration"}]}])
def test_the_builtin_stop_functions_pass(spec):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rows = recorded(check_stop_function,
                        get_registry().build("stop_function", spec, context=stop_context()))
    assert rows["t_max respected"] == (PASSED if spec["kind"] == "end_region" else NOT_APPLICABLE)
    assert {s for c, s in rows.items() if c != "t_max respected"} == {PASSED}
    assert len(caught) == (spec["kind"] != "end_region")


class OneAnswer(FixedDuration):
    def should_stop(self, observations, steps, slots):
        return bool(np.all(super().should_stop(observations, steps, slots)))


class NoLimit(FixedDuration):
    t_max = 5  # claims a limit, stops only after n


class WithLambda(FixedDuration):
    def __init__(self):
        super().__init__(3)
        self.test = lambda steps: steps >= 3


class Forgetful(FixedDuration):
    """Per-execution limits kept outside its own state (in a class-level table)."""

    limits: ClassVar[dict] = {}

    def begin(self, slots, start_observations):
        super().begin(slots, start_observations)
        limits = type(self).limits.setdefault(id(self), np.full(self.num_slots, 99))
        limits[slots] = np.arange(2, 2 + len(slots))

    def should_stop(self, observations, steps, slots):
        limits = type(self).limits.get(id(self), np.full(self.num_slots, 99))
        return np.asarray(steps) >= limits[slots]


@pytest.mark.parametrize("stop, message", [
    (OneAnswer(), (r"should_stop\(observations, steps, slots\): returned shape \(\) for 4 slots; "
     "it must return one bool per slot")),
    (NoLimit(n=50), r"at steps = t_max = 5 it did not stop slot\(s\) \[0, 1, 2, 3\]"),
    (WithLambda(), (r"StopFunction: cannot be checkpointed without pickle: the stop function "
     r"WithLambda.test is the function .*<lambda>")),
    (Forgetful(), r"StopFunction: a copy read back from a checkpoint answered"),
])
@pytest.mark.filterwarnings("ignore::asa_plugin.contracts.checking.CheckWarning")  # no t_max: said
def test_a_broken_stop_function_is_caught(stop, message):
    with pytest.raises(ContractError, match=message):
        check_stop_function(stop)


# ---- integrator -------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["random", "random_biased", "start_obs_avg", "subpath_avg",
                                  "subpath_smooth_avg", "subpath_first"])
def test_the_builtin_integrators_pass(kind):
    rows = recorded(check_integrator, build("integrator", kind))
    assert rows.pop("fit report") == NOT_APPLICABLE  # they report no fit
    assert set(rows.values()) == {PASSED}


@pytest.mark.parametrize("max_row_norm", ["old", None])
@pytest.mark.filterwarnings("ignore:pseudo_rehearsal:UserWarning")  # the tiny scene: said
def test_pseudo_rehearsal_passes_with_its_fit_report(max_row_norm):
    integrator = build("integrator", "pseudo_rehearsal", max_row_norm=max_row_norm)
    assert set(recorded(check_integrator, integrator).values()) == {PASSED}
    assert (integrator.last_fit["row_bound"] is None) == (max_row_norm is None)


class ReportsInfinity:
    """``start_obs_avg`` whose fit report holds an infinity, which JSON cannot carry."""

    def __init__(self, value=float("inf")):
        self.inner = build("integrator", "start_obs_avg")
        self.value = value
        self.last_fit = {}

    def __call__(self, weight, bias, context):
        self.last_fit = {"row_norm": 1.0, "row_bound": self.value}
        return self.inner(weight, bias, context)


def shifts_old_rows(weight, bias, context):
    return torch.cat([weight + 1e-3, weight[:1]]), torch.cat([bias, bias[:1]])


def edits_in_place(weight, bias, context):
    original = weight.clone()
    weight.mul_(2.0)
    return torch.cat([original, original[:1]]), torch.cat([bias, bias[:1]])


def one_row_short(weight, bias, context):
    return weight, bias


@pytest.mark.parametrize("integrator, failed, message", [
    (shifts_old_rows, "old rows unchanged", r"Integrator.__call__: returned row 0 changed"),
    (edits_in_place, "inputs unchanged", r"changed the weight or bias tensors it was given"),
    (one_row_short, "grown head", (r"Integrator.__call__: the integrator function .* returned a "
     r"weight of shape \(4, 5\), expected \(5, 5\)")),
    (ReportsInfinity(), "fit report", (r"Integrator \(ReportsInfinity\).last_fit: row_bound = inf: "
     r"JSON has no NaN or infinity, .* report None")),
    (ReportsInfinity("far"), "fit report", r"\['row_bound'\]: is a str; it must be a number or None"),
])
def test_a_broken_integrator_is_caught(integrator, failed, message):
    assert_fails(failed, message, check_integrator, integrator)


# ---- skill factory ----------------------------------------------------------------------


def test_the_sb3_factory_with_a_tiny_budget_passes():
    factory = build("skill_factory", "sb3", iterations=1, steps_per_iteration=16, num_envs=2,
                    horizon=8, net_arch=[8], algorithm="ppo", warm_start="replay",
                    warm_start_epochs=2)
    assert set(recorded(check_skill_factory, factory, ToySuite()).values()) == {PASSED}


class Unmarked:
    """A skill of a class not marked checkpointable."""

    name = "unmarked"

    def __init__(self, skill):
        self.skill, self.stop_function = skill, skill.stop_function

    def reset(self, num_slots, rng):
        self.skill.reset(num_slots, rng)

    def begin(self, slots, start_observations):
        self.skill.begin(slots, start_observations)

    def act(self, observations, steps, slots):
        return self.skill.act(observations, steps, slots)


@pytest.mark.parametrize("factory, message", [
    (lambda candidate, context: ToySuite().skills()[0],
     (r"SkillFactory.__call__\(candidate, context\): returned Move; it must return an "
     "asa_plugin.contracts.protocols.TrainedSkill")),
    (lambda candidate, context: TrainedSkill(Unmarked(ToySuite().skills()[0]),
                                             info={"rate": float("nan")}),
     r"TrainedSkill.info: does not fit in events.jsonl \(strict JSON"),
    (lambda candidate, context: TrainedSkill(Unmarked(ToySuite().skills()[0])),
     r"TrainedSkill.skill: cannot be checkpointed without pickle: .*Unmarked"),
])
def test_a_broken_skill_factory_is_caught(factory, message):
    with pytest.raises(ContractError, match=message):
        check_skill_factory(factory, ToySuite())


# ---- asa check ----------------------------------------------------------------------------


def test_asa_check_on_the_main_example_is_green(capsys):
    from asa_plugin.cli import main

    assert main(["check", str(EXAMPLES / "coin_gatherer.yaml")]) == 0
    out = capsys.readouterr().out
    assert re.search(r"^adapter +options +resume equals an uninterrupted run +passed$", out,
                     flags=re.MULTILINE)
    roles = {line.split()[0] for line in out.splitlines()[1:] if line.endswith("passed")}
    assert roles == {"env", "adapter", "detector", "decision_rule", "reward", "stop_function",
                     "integrator", "skill_factory"}
    assert re.search(r"^\d+ passed, 0 failed", out, flags=re.MULTILINE)


class BrokenPlugin:
    """A plugin with an integrator that moves the old rows."""

    @hookimpl
    def asa_register_integrators(self, register):
        register("shifts_old_rows", lambda: shifts_old_rows, description="broken on purpose")


def test_asa_check_on_a_broken_plugin_is_red(tmp_path, capsys):
    from asa_plugin.cli import main
    from asa_plugin.plugins.registry import get_plugin_manager, reset_registry

    spec = yaml.safe_load((EXAMPLES / "coin_gatherer.yaml").read_text())
    spec["integrator"] = {"kind": "shifts_old_rows"}
    (tmp_path / "broken.yaml").write_text(yaml.safe_dump(spec))
    reset_registry()
    get_plugin_manager().register(BrokenPlugin(), name="broken-plugin")
    try:
        assert main(["check", str(tmp_path / "broken.yaml")]) == 1
    finally:
        get_plugin_manager().unregister(name="broken-plugin")
        reset_registry()
    out = capsys.readouterr().out
    assert re.search(r"^integrator +shifts_old_rows +old rows unchanged +failed$", out,
                     flags=re.MULTILINE)
    assert re.search(r"^integrator +shifts_old_rows +inputs unchanged +not run$", out,
                     flags=re.MULTILINE)
    assert "integrator shifts_old_rows, old rows unchanged: Integrator.__call__: returned row 0 " \
           "changed" in out
    assert re.search(r"^adapter +options +resume equals an uninterrupted run +passed$", out,
                     flags=re.MULTILINE)
    assert re.search(r"^\d+ passed, 1 failed", out, flags=re.MULTILINE)


class NoReferences(ToySuite):
    def reference_skills(self):
        return {}


def test_a_suite_without_reference_skills_passes_with_a_warning_the_table_shows():
    from asa_plugin.checks.command import _Table, format_rows
    from asa_plugin.checks.suite import check_suite

    with pytest.warns(CheckWarning, match=r"reference_skills\(\) is empty: the skill-quality "
                      "experiment"):
        check_suite(NoReferences())
    table = _Table()
    table.run("env", "toy/Grid-v0", lambda record: check_suite(NoReferences(), record=record))
    assert {row.status for row in table.rows} == {PASSED}
    text = format_rows(table.rows, table.notes)
    assert "warnings:\n  env toy/Grid-v0: EnvSuite (NoReferences).reference_skills() is empty" \
        in text
