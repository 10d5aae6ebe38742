"""The ASA training loop behind ``asa run``.

One run trains the high level of an HRL agent (the *adapter*) for ``budget.iterations``
iterations. After each iteration ASA looks at the iteration's batch of high-level
trajectories:

1. ``candidates = detector.detect(batch)``: skill sequences ranked by f-score;
2. ``chosen = decision_rule.decide(iteration, candidates, n_added)``: add a skill now?
3. if so, fit the normaliser phi on the batch, build the reward and the new skill's stop
   function, train the skill (``skill_factory``), and integrate it (``adapter.add_skill``).

A run directory holds the resolved spec, ``metrics.csv``, ``events.jsonl``, TensorBoard logs,
``checkpoint/`` (the whole hierarchy, written atomically), ``provenance.json`` (the code and
library versions of each process that ran it) and ``curve.png``. ``asa run --resume
DIR`` continues from the last checkpoint.
"""

from __future__ import annotations

import csv
import json
import os
import random
import shutil
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from asa_plugin.contracts.boundary import PluginOutputError, networks, non_finite_parameters
from asa_plugin.contracts.checking import ContractError, check_iteration, check_members
from asa_plugin.contracts.protocols import TrainedSkill, optional_member, skill_names
from asa_plugin.contracts.records import Candidate
from asa_plugin.detection.decision import policy_entropy
from asa_plugin.errors import AsaError
from asa_plugin.plugins.registry import PluginError, did_you_mean
from asa_plugin.run.checkpoints import (
    COMPLETE,
    LEGACY_RUNNER_STATE,
    RUNNER_STATE,
    CheckpointRefused,
    check_checkpoint,
    pickled_files,
    read_runner_state,
    write_record,
    write_runner_state,
)
from asa_plugin.run.folder import CHECKPOINTS, clear_for_restart
from asa_plugin.run.logs import checked_logs, event_line, restore_logs, save_log_copies
from asa_plugin.run.provenance import record_provenance
from asa_plugin.storage.files import (
    DamagedFileError,
    RunLockedError,
    atomic_write_text,
    is_resource_fault,
    lock_run_dir,
    name_path,
    read_back,
    unlock_run_dir,
)
from asa_plugin.storage.plain_state import NotPlainData

METRIC_FIELDS = [
    "iteration",
    "avg_discounted_return",
    "avg_return",
    "avg_episode_length",
    "termination_rate",
    "policy_entropy",
    "n_episodes",
    "n_skills",
    "low_level_steps",
    "wall_time",
]
BUDGET_KEYS = ("iterations", "steps_per_iteration")
CHECKPOINT = "checkpoint"


def checkpoint_candidates(out_dir: Path) -> list[Path]:
    """The checkpoints of a run directory a resume may load, newest first: ``checkpoint``,
    ``checkpoint.tmp`` if it was completed (a crash between the two renames of
    :meth:`Run.save_checkpoint`), ``checkpoint.old`` (the previous one). A checkpoint of an
    earlier version (its runner state pickled) is listed too: a resume refuses it, naming
    ``asa convert-checkpoint``, and a new run does not overwrite it."""
    out_dir = Path(out_dir)
    found = []
    for name, needs_marker in ((CHECKPOINT, False), (CHECKPOINT + ".tmp", True),
                               (CHECKPOINT + ".old", False)):
        path = out_dir / name
        state = (path / RUNNER_STATE).exists() or (path / LEGACY_RUNNER_STATE).exists()
        if state and (not needs_marker or (path / COMPLETE).exists()):
            found.append(path)
    return found


def plugin_failure(exc: BaseException, where: str | None = None) -> PluginError | None:
    """A :class:`PluginError` naming the third-party plugin whose code raised ``exc`` (its
    distribution, the roles it registered and the function), or None when no frame of the
    traceback belongs to a plugin other than asa-plugin's own (with ``where``: always one)."""
    import traceback

    from asa_plugin.plugins.registry import (
        BUILTIN_DISTRIBUTION,
        get_plugin_manager,
        get_registry,
        plugin_distribution,
    )

    modules: dict[str, tuple[str, str, set[str]]] = {}  # module -> (plugin, source, roles)
    for reg in get_registry().registrations():
        if reg.distribution == BUILTIN_DISTRIBUTION:
            continue
        module = reg.module  # named without importing a factory registered by path
        entry = modules.setdefault(module, (reg.plugin, reg.source, set()))
        entry[2].add(f"{reg.role} {reg.name!r}")
    pm = get_plugin_manager()
    third_party = [(name, plugin) for name, plugin in pm.list_name_plugin()
                   if plugin_distribution(name)[0] != BUILTIN_DISTRIBUTION]
    for name, plugin in third_party:
        module = getattr(plugin, "__name__", None) or type(plugin).__module__
        if module:
            modules.setdefault(module, (name, f"plugin {name}", set()))
    objects = {id(plugin): name for name, plugin in third_party}
    culprit = None
    for frame, line in traceback.walk_tb(exc.__traceback__):
        owner = objects.get(id(frame.f_locals.get("self")))
        if owner is not None:  # a method of a plugin object: that plugin
            culprit = ((owner, f"plugin {owner}", set()), frame.f_code.co_filename, line,
                       frame.f_code.co_name)
            continue
        module = frame.f_globals.get("__name__", "")
        for prefix, entry in modules.items():
            if prefix and (module == prefix or module.startswith(prefix + ".")):
                culprit = (entry, frame.f_code.co_filename, line, frame.f_code.co_name)
    if culprit is None:
        if where is None:
            return None
        return PluginError(f"{where} failed: {type(exc).__name__}: {exc}")
    (plugin, source, roles), filename, line, function = culprit
    what = f" ({', '.join(sorted(roles))})" if roles else ""
    place = f" in {where}" if where else ""
    return PluginError(
        f"plugin {plugin!r} ({source}){what} raised {type(exc).__name__}: {exc}{place}, at "
        f"{filename}:{line} in {function}(); fix the plugin or leave its strategies out of the spec"
    )


def _damage(exc: BaseException, checkpoint: Path) -> str:
    """What is wrong with a checkpoint, naming the damaged file where the error tells it."""
    if isinstance(exc, DamagedFileError):
        return str(exc)
    name = getattr(exc, "filename", None)
    text = f"{type(exc).__name__}: {exc}"
    return f"{name}: {text}" if name else f"{text} (a damaged file under {checkpoint})"


class RunError(AsaError, RuntimeError):
    """A run cannot start or continue; the message says why and what to do."""


class BuildError(RunError):
    """A component could not be built from its (valid-looking) spec section."""

    def __init__(self, section: str, message: str):
        self.section = section
        super().__init__(f"{section}: {message}")


def seed_everything(seed: int) -> None:
    """Seed Python, numpy's legacy global RNG and torch (components use their own Generators)."""
    import torch

    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)


@dataclass
class RunnerState:
    """What the loop itself needs to resume (the adapter saves its own state)."""

    next_iteration: int = 0
    n_added: int = 0
    decision_rule_state: dict | None = None
    wall_time: float = 0.0
    low_level_steps: int = 0
    added_skills: list | None = None  # [{"iteration", "skills", "f_score", "name"}]
    timings: dict | None = None  # seconds per phase, see TIMING_PHASES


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


def _first_of(bad: list[str]) -> str:
    """The first non-finite parameter of ``non_finite_parameters`` and how many more there are."""
    more = f" (and {len(bad) - 1} more parameter(s))" if len(bad) > 1 else ""
    return bad[0] + more


class Run:
    """One ASA run: builds every component from a validated spec and drives the loop."""

    def __init__(self, spec: Any, out_dir: Path, *, show_progress: bool = True):
        from asa_plugin.plugins.registry import get_registry

        self.spec = spec
        self.out_dir = Path(out_dir)
        self.show_progress = show_progress
        self.registry = get_registry()
        #: the adapter's networks the check after each update looks at, found again whenever
        #: its number of skills changes (an added skill grows or replaces heads)
        self._updated_networks: tuple[int, list] | None = None
        seed_everything(spec.seed)

        build = self._build
        self.suite = build("env", "env", spec.env)
        self.adapter = build(
            "adapter",
            "adapter",
            spec.adapter,
            suite=self.suite,
            seed=spec.seed,
            steps_per_iteration=spec.budget.steps_per_iteration,
        )
        self.skill_cap = optional_member(self.adapter, "skill_cap", "HRLAdapter") or \
            optional_member(self.suite, "skill_cap", "EnvSuite")
        self.detector = build("detector", "detector", self._resolve_max_duration(spec.detector))
        self.decision_rule = build("decision_rule", "decision_rule", spec.decision_rule)
        set_run_length = optional_member(self.decision_rule, "set_run_length", "DecisionRule")
        if set_run_length is not None:
            set_run_length(spec.budget.iterations)
        self._check_required_metrics()
        self.integrator = build("integrator", "integrator", spec.integrator)
        self.skill_factory = build("skill_training", "skill_factory", spec.skill_training)
        ref = spec.reference_skill
        if ref is not None:
            names = sorted(self.suite.reference_skills())
            if ref.name not in names:
                raise BuildError("reference_skill.name", (
                    f"the env suite {spec.env.kind!r} has no reference skill {ref.name!r}"
                    f"{did_you_mean(ref.name, names)} (known: {', '.join(names)})"))
        try:
            check_members(self.suite, self.adapter)
        except ContractError as exc:
            raise BuildError("adapter", str(exc)) from None
        self.state = RunnerState(added_skills=[], timings={})
        self._tb = None

    def _check_required_metrics(self) -> None:
        """Refuse a decision rule that needs a metric this run cannot compute."""
        needed = tuple(optional_member(self.decision_rule, "required_metrics", "DecisionRule") or ())
        can = {"policy_entropy"} if optional_member(
            self.adapter, "action_probabilities", "HRLAdapter") is not None else set()
        missing = [m for m in needed if m not in can]
        if missing:
            raise BuildError("decision_rule", (
                f"the rule needs the metric(s) {', '.join(missing)}, which the adapter "
                f"{self.spec.adapter.kind!r} cannot report: policy_entropy needs an adapter with "
                "action_probabilities(observations) (the bundled options, option_critic and "
                "hippo adapters have it). Leave out the rule setting that needs it (for "
                "f_score_jump: max_policy_entropy), or add action_probabilities to the adapter"))

    def _policy_entropy(self, batch: Any) -> float | None:
        """The high level's mean normalised entropy at the batch's decision points (None when
        the adapter has no action_probabilities; NaN when the batch has no decision)."""
        probabilities = optional_member(self.adapter, "action_probabilities", "HRLAdapter")
        if probabilities is None:
            return None
        parts = [t.observations[:-1] for t in batch.trajectories if len(t)]
        if not parts:
            return float("nan")
        return policy_entropy(probabilities(np.concatenate(parts, axis=0)))

    def _build(self, section: str, role: str, config: Any, **extra: Any) -> Any:
        """``registry.build``; a factory's refusal (ValueError, TypeError, ImportError...)
        becomes a :class:`BuildError` naming the spec section."""
        try:
            return self.registry.build(role, config, **extra)
        except AsaError:
            raise
        except (ValueError, TypeError, ImportError, KeyError, AssertionError) as exc:
            raise BuildError(section, f"{type(exc).__name__}: {exc}" if not str(exc) else str(exc)
                             ) from exc

    def _resolve_max_duration(self, detector: Any) -> Any:
        """``detector.max_duration: t_max`` becomes the new skill's step limit in steps."""
        if getattr(detector, "max_duration", None) != "t_max":
            return detector
        from asa_plugin.training.stop_functions import resolve_t_max

        t_max = getattr(self.spec.stop_function, "t_max", None)
        if t_max is None:
            raise RunError(
                f"detector.max_duration is 't_max', but stop_function "
                f"{self.spec.stop_function.kind!r} has no t_max; give max_duration in primitive "
                "steps, or use a stop function with t_max (end_region)"
            )
        try:
            steps = resolve_t_max(t_max, self.skill_cap)
        except ValueError as exc:
            raise RunError(str(exc)) from None
        return detector.model_copy(update={"max_duration": steps})

    # ------------------------------------------------------------------ files
    @property
    def checkpoint_dir(self) -> Path:
        return self.out_dir / CHECKPOINT

    def _event(self, kind: str, iteration: int, **payload: Any) -> None:
        path = self.out_dir / "events.jsonl"
        line = event_line(path, {"event": kind, "iteration": iteration, **payload})
        try:
            with open(path, "a") as f:
                f.write(line)
        except OSError as exc:  # ENOSPC from write() names no file
            raise name_path(exc, path)

    def _metrics_row(self, row: dict[str, Any]) -> None:
        path = self.out_dir / "metrics.csv"
        new = not path.exists()
        try:
            with open(path, "a", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=METRIC_FIELDS, extrasaction="ignore")
                if new:
                    writer.writeheader()
                writer.writerow(row)
        except OSError as exc:
            raise name_path(exc, path)
        if self._tb is not None:
            for key, value in row.items():
                if key == "iteration" or not isinstance(value, (int, float)):
                    continue
                # the fixed metrics.csv columns under asa/, the adapter's own diagnostics
                # (losses, entropies, ...) under adapter/
                group = "asa" if key in METRIC_FIELDS else "adapter"
                self._tb.add_scalar(f"{group}/{key}", float(value), row["iteration"])

    def _open_tensorboard(self) -> None:
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # tensorboard missing: metrics.csv still has everything
            self._tb = None
            return
        self._tb = SummaryWriter(log_dir=str(self.out_dir / "tensorboard"))

    def _time(self, phase: str, seconds: float) -> None:
        if self.state.timings is None:  # checkpoints written before timings were kept
            self.state.timings = {}
        self.state.timings[phase] = self.state.timings.get(phase, 0.0) + float(seconds)

    def _log(self, message: str) -> None:
        if self.show_progress:
            print(message, file=sys.stderr, flush=True)

    def save_checkpoint(self) -> None:
        """Write adapter + runner state into ``checkpoint/`` atomically, keeping the previous
        one as ``checkpoint.old`` (what a resume falls back to if the newest is damaged).

        The new checkpoint is written to ``checkpoint.tmp`` and marked complete last; then
        ``checkpoint`` becomes ``checkpoint.old`` and ``checkpoint.tmp`` becomes ``checkpoint``.
        A crash at any moment leaves at least one complete checkpoint (see
        :func:`checkpoint_candidates`). Nothing in it is a pickle (the runner's state is JSON;
        an adapter that writes one is stopped here), and ``COMPLETE`` records the sha256 of
        every file and of ``spec.yaml`` (see :mod:`asa_plugin.run.checkpoints`).
        """
        self._check_finite_weights()
        started = time.perf_counter()
        tmp = self.out_dir / (CHECKPOINT + ".tmp")
        old = self.out_dir / (CHECKPOINT + ".old")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        not_now = f"{self.out_dir}: not checkpointing iteration {self.state.next_iteration}: "
        try:
            self.adapter.save(tmp / "adapter")
            self.state.decision_rule_state = self.decision_rule.state_dict()
            write_runner_state(tmp / RUNNER_STATE, self.state)
        except NotPlainData as exc:
            raise RunError(f"{not_now}{exc}") from None
        for path, what in pickled_files(tmp / "adapter"):
            raise RunError(
                f"{not_now}the adapter {self.spec.adapter.kind!r} wrote {path}, {what}, which "
                "could run code when a resume reads it; an adapter must save without pickle "
                "(state dicts read by torch.load(weights_only=True), the rest with "
                "asa_plugin.storage.plain_state: see docs/writing_an_adapter.md)")
        logs = save_log_copies(self.out_dir, tmp)  # what a resume rebuilds damaged logs from
        write_record(tmp, self.out_dir, self.state.next_iteration, logs)  # COMPLETE, last
        if self.checkpoint_dir.exists():
            shutil.rmtree(old, ignore_errors=True)
            os.replace(self.checkpoint_dir, old)
        os.replace(tmp, self.checkpoint_dir)
        self._time("checkpointing", time.perf_counter() - started)

    def _check_finite_weights(self) -> None:
        """Refuse to checkpoint weights that hold a NaN or an infinity (a diverged update, an
        integrator's NaN row): a checkpoint of them would make every resume fail the same way.
        The previous checkpoint stays as it is."""
        bad = non_finite_parameters(self.adapter, "adapter")
        if bad:
            raise RunError(
                f"{self.out_dir}: not checkpointing iteration {self.state.next_iteration}: the "
                f"adapter {self.spec.adapter.kind!r} has non-finite weights, {_first_of(bad)}"
                "; the training diverged or a component (integrator, skill) wrote them. The "
                f"last checkpoint ({self.checkpoint_dir}) is kept: find the cause (e.g. a "
                "smaller learning rate or step size, another integrator), then resume from it "
                f"with `asa run --resume {self.out_dir}` or start anew"
            )

    def load_checkpoint(self) -> None:
        """Restore the newest loadable checkpoint (``checkpoint``, a complete
        ``checkpoint.tmp``, then ``checkpoint.old``); a damaged one (a file that does not
        match the sha256 recorded in its ``COMPLETE``) is reported and skipped. A checkpoint
        holding a pickle, or a ``spec.yaml`` changed since the checkpoint, is refused
        (:class:`~asa_plugin.run.checkpoints.CheckpointRefused`), never loaded."""
        candidates = checkpoint_candidates(self.out_dir)
        if not candidates:
            raise RunError(
                f"{self.out_dir}: no checkpoint to resume from ({self.checkpoint_dir}/"
                f"{RUNNER_STATE} is missing: the run stopped before its first checkpoint); "
                f"start it over with `asa run SPEC --out {self.out_dir}` (without --resume: "
                "the files it wrote are removed first)"
            )
        problems = []
        for path in candidates:
            try:
                check_checkpoint(path, self.out_dir, RESUMABLE_CHANGES)  # before reading it
                self._load_checkpoint_from(path)
                logs = checked_logs(self.out_dir, path)  # damaged logs and their copies too
            except CheckpointRefused:
                raise
            except Exception as exc:  # noqa: BLE001 - damaged: say which file, try the next
                problems.append(f"{path}: {_damage(exc, path)}")
                self._log(f"cannot resume from {problems[-1]}; trying an older checkpoint")
                self._rebuild_components()
                continue
            if problems:
                self._log(f"resumed from {path} (iteration {self.state.next_iteration})")
            restore_logs(self.out_dir, self.state.next_iteration, path, logs, self._log)
            return
        raise RunError(
            f"{self.out_dir}: no loadable checkpoint:\n  " + "\n  ".join(problems) +
            "\nThe run cannot continue; start it anew in another directory (--out)"
        )

    def _load_checkpoint_from(self, path: Path) -> None:
        state = read_back(path / RUNNER_STATE, read_runner_state)
        self.adapter.load(path / "adapter")
        self.state = state
        if self.state.decision_rule_state is not None:
            self.decision_rule.load_state_dict(self.state.decision_rule_state)

    def _rebuild_components(self) -> None:
        """Fresh adapter and decision rule (after a failed load left them half restored)."""
        spec = self.spec
        self.adapter = self.registry.build("adapter", spec.adapter, suite=self.suite,
                                           seed=spec.seed,
                                           steps_per_iteration=spec.budget.steps_per_iteration)
        self.decision_rule = self.registry.build("decision_rule", spec.decision_rule)
        set_run_length = optional_member(self.decision_rule, "set_run_length", "DecisionRule")
        if set_run_length is not None:
            set_run_length(spec.budget.iterations)
        self.state = RunnerState(added_skills=[], timings={})

    # ------------------------------------------------------------------ ASA steps
    def _add_asa_skill(self, iteration: int, chosen: Any, batch: Any) -> None:
        """Train a skill for ``chosen`` and integrate it (steps 2 and 3 of ASA)."""
        from asa_plugin.contracts.protocols import SkillTrainingContext
        from asa_plugin.training.normalization import goal_normalizer
        from asa_plugin.training.stop_functions import StopFunctionContext

        goal = self.spec.skill_goal
        normalizer = goal_normalizer(batch, chosen, goal.dims, goal.max_change_rate)
        ignored_dims = np.flatnonzero(normalizer.ignored).tolist()
        reward = self.registry.build("reward", self.spec.reward)
        stop_context = StopFunctionContext(
            end_observations=chosen.end_observations,
            normalizer=normalizer,
            predicates=optional_member(self.suite, "predicates", "EnvSuite"),
            skill_cap=self.skill_cap,
        )
        stop_function = self.registry.build("stop_function", self.spec.stop_function, context=stop_context)
        name = f"asa_{self.state.n_added + 1}"
        curve: list[dict[str, float]] = []

        budget = getattr(getattr(self.skill_factory, "params", None), "iterations", None)
        bar = _progress_bar(None, total=budget, initial=0, enabled=self.show_progress,
                            desc=f"  {name} skill training", unit="it", leave=False)

        def progress(i: int, metrics: dict[str, float]) -> None:
            curve.append({"iteration": i, **metrics})
            bar.update(1)
            bar.set_postfix(success=f"{metrics.get('success_rate', float('nan')):.3f}")

        context = SkillTrainingContext(
            make_vector_env=self.suite.make_vector_env,
            reward=reward,
            normalizer=normalizer,
            stop_function=stop_function,
            seed=self.spec.seed * 1000 + 17 + self.state.n_added,
            name=name,
            progress=progress,
            skills=_adapter_skills(self.adapter),
            skill_cap=self.skill_cap,
        )
        sequence_names = skill_names(context.skills, chosen.skills)
        started = time.perf_counter()
        try:
            trained = self.skill_factory(chosen, context)
            self._returned("skill_factory", self.spec.skill_training, trained,
                           isinstance(trained, TrainedSkill), "a TrainedSkill")
        finally:
            bar.close()
        self._hook("asa_skill_trained", iteration=iteration, trained=trained)
        self.adapter.add_skill(trained, self.integrator, chosen)
        skill_index = self.adapter.n_skills - 1
        self._hook("asa_skill_integrated", iteration=iteration, skill_index=skill_index, candidate=chosen)
        self.state.n_added += 1
        self.state.added_skills.append(
            {"iteration": iteration, "name": name, **chosen.summary()}
        )
        info = dict(trained.info or {})
        final = (trained.curve or curve)[-1] if (trained.curve or curve) else {}
        self._log(
            f"iteration {iteration}: added skill {name} (high-level action {skill_index}) for "
            f"{list(chosen.skills)}; trained {time.perf_counter() - started:.0f} s, "
            f"{len(trained.curve or curve)} iterations, last success rate "
            f"{final.get('success_rate', float('nan')):.3f}"
            + (f"; stopped early: {info['early_stop']}" if "early_stop" in info else "")
        )
        self._event(
            "skill_added",
            iteration,
            name=name,
            skill_index=skill_index,
            source="asa",
            training_seconds=time.perf_counter() - started,
            ignored_dims=ignored_dims,
            curve=trained.curve or curve,
            training_info=info,
            **chosen.summary(),
            **({"skill_names": sequence_names} if sequence_names else {}),
        )

    def _add_reference_skill(self, iteration: int, candidates: list) -> None:
        """Integrate a hand-made reference skill (skill-quality experiment)."""
        from asa_plugin.contracts.protocols import TrainedSkill

        ref = self.spec.reference_skill
        skills = self.suite.reference_skills()
        if ref.name not in skills:
            raise RunError(
                f"reference_skill.name: the env suite {self.spec.env.kind!r} has no reference "
                f"skill {ref.name!r}; choose one of {sorted(skills)}"
            )
        candidate = candidates[0] if candidates else None
        self.adapter.add_skill(TrainedSkill(skill=skills[ref.name]), self.integrator, candidate)
        self.state.n_added += 1
        self.state.added_skills.append({"iteration": iteration, "name": ref.name})
        self._event(
            "skill_added", iteration, name=ref.name, skill_index=self.adapter.n_skills - 1,
            source="reference",
        )

    def _hook(self, name: str, **kwargs: Any) -> None:
        from asa_plugin.plugins.registry import get_plugin_manager

        try:
            getattr(get_plugin_manager().hook, name)(**kwargs)
        except AsaError:
            raise
        except Exception as exc:
            raise plugin_failure(exc, f"lifecycle hook {name}") from exc

    def _returned(self, role: str, section: Any, value: Any, ok: bool, wanted: str) -> Any:
        """``value`` if ``ok``, else a :class:`PluginError` naming the strategy that returned it."""
        if ok:
            return value
        reg = self.registry.get(role, section.kind)
        raise PluginError(
            f"{role} {reg.name!r} of plugin {reg.plugin!r} ({reg.source}) returned "
            f"{type(value).__name__} {value!r:.80}; it must return {wanted} "
            "(see asa_plugin.contracts.protocols)"
        )

    def _strategy(self, role: str) -> str:
        """``role 'kind' of plugin 'name' (source)``: the component of the spec in ``role``."""
        section = getattr(self.spec, {"skill_factory": "skill_training"}.get(role, role))
        reg = self.registry.get(role, section.kind)
        return f"{role} {reg.name!r} of plugin {reg.plugin!r} ({reg.source})"

    def _check_candidates(self, candidates: list) -> None:
        """Each candidate's count an integer >= 0, null count and f-score finite numbers (a
        NaN f-score would reach the decision rule and ``events.jsonl``)."""
        real = (int, float, np.integer, np.floating)
        for i, c in enumerate(candidates):
            count, null, f = c.count, c.null_count, c.f_score
            problem = None
            if not isinstance(count, (int, np.integer)) or isinstance(count, bool) or count < 0:
                problem = f"count {count!r}"
            elif not isinstance(null, real) or isinstance(null, bool) or not np.isfinite(null):
                problem = f"null_count {null!r}"
            elif not isinstance(f, real) or isinstance(f, bool) or not np.isfinite(f):
                problem = f"f_score {f!r}"
            if problem is not None:
                raise PluginError(
                    f"{self._strategy('detector')} returned candidate {i} (skills "
                    f"{list(c.skills)!r:.60}) with {problem}; a candidate's count must be an "
                    "integer >= 0 and its null_count and f_score finite numbers: fix the "
                    "detector (an f-score C / C_H is infinite or NaN when the null count C_H "
                    "is 0)"
                )

    def _check_updated_weights(self, iteration: int) -> None:
        """The adapter's weights finite after its update: a diverged update is reported here,
        naming the adapter, not as a torch error about NaN logits in the next sampling or
        policy-entropy pass; nothing of the iteration is kept. The networks are found once per
        number of skills (the walk over the adapter's objects took ~55 ms per iteration for the
        options adapter; the check itself well under 1 ms); the check before each checkpoint
        walks again."""
        n_skills = self.adapter.n_skills
        if self._updated_networks is None or self._updated_networks[0] != n_skills:
            self._updated_networks = (n_skills, networks(self.adapter, "adapter"))
        bad = non_finite_parameters(self.adapter, "adapter",
                                    found_networks=self._updated_networks[1])
        if bad:
            raise PluginError(
                f"{self._strategy('adapter')}: the update of iteration {iteration} left "
                f"non-finite weights, {_first_of(bad)}"
                "; the training diverged: lower the adapter's step size or learning rate (or "
                "scale the env's rewards), then resume from the last checkpoint with "
                f"`asa run --resume {self.out_dir}` or start anew"
            )

    def _time_adapter(self, metrics: dict[str, Any], seconds: float) -> None:
        """Split an iteration's time by the adapter's own ``time_sampling`` / ``time_update``."""
        sampling = metrics.get("time_sampling", float("nan"))
        update = metrics.get("time_update", float("nan"))
        if np.isfinite(sampling) and np.isfinite(update):
            self._time("sampling", sampling)
            self._time("learner_update", update)
            self._time("adapter_other", max(0.0, seconds - sampling - update))
        else:
            self._time("adapter_other", seconds)

    # ------------------------------------------------------------------ the loop
    def run(self, resume: bool = False) -> Path:
        """Train (or continue, with ``resume``) the run; one process at a time per directory."""
        try:
            lock_run_dir(self.out_dir)
        except RunLockedError as exc:
            raise RunError(str(exc)) from None
        try:
            return self._run(resume)
        except PluginOutputError as exc:  # an env's or a plugin's output, checked where it entered
            raise PluginError(f"{self._strategy(exc.role)}: {exc}") from exc
        except AsaError:
            raise
        except Exception as exc:
            if is_resource_fault(exc):  # the machine's (disk full, read-only, memory), not a bug
                if isinstance(exc, OSError):
                    name_path(exc, self.out_dir)
                raise
            failure = plugin_failure(exc)
            if failure is None:
                raise  # not a plugin's: a bug of asa-plugin itself, with its traceback
            raise failure from exc
        finally:
            unlock_run_dir(self.out_dir)

    def _run(self, resume: bool) -> Path:
        self._log(f"asa run {self.spec.name!r} (seed {self.spec.seed}): writing to {self.out_dir}")
        if resume:
            self.load_checkpoint()
            if self.spec.budget.iterations < self.state.next_iteration:
                raise RunError(
                    f"--resume {self.out_dir}: budget.iterations {self.spec.budget.iterations} "
                    f"is below the {self.state.next_iteration} iterations the run has done; a "
                    "budget can only be extended"
                )
        record_provenance(self.out_dir, self.state.next_iteration)
        self._open_tensorboard()
        spec = self.spec
        iterations = range(self.state.next_iteration, spec.budget.iterations)
        bar = _progress_bar(iterations, total=spec.budget.iterations, initial=self.state.next_iteration,
                            enabled=self.show_progress)
        every = spec.checkpoint_every
        batch = None
        try:
            first = self.state.next_iteration
            for iteration in bar:
                started = time.perf_counter()
                n_skills = self.adapter.n_skills
                metrics = self.adapter.train_iteration()
                self._check_updated_weights(iteration)
                trained_at = time.perf_counter()
                batch = self.adapter.collect_batch()
                if iteration == first:  # the adapter's promises, checked once per process
                    check_iteration(self.adapter, metrics, batch, n_skills,
                                    require_states=spec.decision_rule.kind != "never")
                self._time_adapter(metrics, trained_at - started)
                batch.iteration = iteration
                entropy = self._policy_entropy(batch)
                if entropy is not None:  # rounded: the rule sees the value metrics.csv keeps
                    metrics = {**metrics, "policy_entropy": round(entropy, 6)}
                candidates = self.detector.detect(batch)
                self._returned("detector", spec.detector, candidates,
                               isinstance(candidates, list)
                               and all(isinstance(c, Candidate) for c in candidates),
                               "a list of Candidate, best first")
                self._check_candidates(candidates)
                self._hook("asa_candidate_found", iteration=iteration, candidates=candidates)
                self._event(
                    "candidates", iteration, top=[c.summary() for c in candidates[:5]],
                    n_candidates=len(candidates),
                )
                observe = optional_member(self.decision_rule, "observe", "DecisionRule")
                if observe is not None:
                    observe(metrics)
                chosen = self.decision_rule.decide(iteration, candidates, self.state.n_added)
                self._returned("decision_rule", spec.decision_rule, chosen,
                               chosen is None or any(chosen is c for c in candidates),
                               "None or one of the candidates it was given")
                self._time("detection", time.perf_counter() - trained_at)
                if chosen is not None:
                    self._event("decision", iteration, add=True, **chosen.summary())
                    self._log(
                        f"iteration {iteration}: detected {list(chosen.skills)} (count "
                        f"{chosen.count}, f-score {chosen.f_score:.2f}); training a new skill"
                    )
                    training_started = time.perf_counter()
                    self._add_asa_skill(iteration, chosen, batch)
                    self._time("skill_training", time.perf_counter() - training_started)
                ref = getattr(spec, "reference_skill", None)
                if ref is not None and ref.at_iteration == iteration:
                    self._add_reference_skill(iteration, candidates)

                self.state.wall_time += time.perf_counter() - started
                self.state.low_level_steps += int(metrics.get("low_level_steps", 0))
                row = {
                    **metrics,
                    "iteration": iteration,
                    "n_skills": self.adapter.n_skills,
                    "low_level_steps": self.state.low_level_steps,
                    "wall_time": round(self.state.wall_time, 3),
                }
                self._metrics_row(row)
                self._hook("asa_iteration_end", iteration=iteration, metrics=row)
                self.state.next_iteration = iteration + 1
                bar.set_postfix(
                        ret=f"{row.get('avg_return', float('nan')):.2f}",
                        disc=f"{row.get('avg_discounted_return', float('nan')):.3f}",
                        skills=row["n_skills"],
                    )
                if self.state.next_iteration % every == 0 or self.state.next_iteration == spec.budget.iterations:
                    self.save_checkpoint()
        finally:
            if self._tb is not None:
                self._tb.close()
        timings = dict(self.state.timings or {})
        atomic_write_text(self.out_dir / "timings.json", json.dumps(timings, indent=2) + "\n")
        self._log("where the time went:\n" + format_timings(timings))
        from asa_plugin.run.plotting import plot_run_curve

        plot_batch = optional_member(self.suite, "plot_batch", "EnvSuite")
        if batch is not None and plot_batch is not None:
            plot_batch(batch, self.out_dir / "visitation.png",
                       title=f"{spec.name}: high-level steps of the last iteration")
        plot_run_curve(self.out_dir / "metrics.csv", self.out_dir / "curve.png", events=self.out_dir / "events.jsonl")
        return self.out_dir


class _NoBar:
    """What ``_progress_bar`` gives when progress is off: iterates, ignores the rest."""

    def __init__(self, iterable: Any):
        self.iterable = iterable

    def __iter__(self):
        return iter(self.iterable)

    def update(self, n: int = 1) -> None:
        pass

    def set_postfix(self, **kwargs: Any) -> None:
        pass

    def close(self) -> None:
        pass


def _progress_bar(iterable, total: int | None, initial: int, enabled: bool, desc: str = "asa run",
                  unit: str = "it", leave: bool = True):
    if not enabled:
        return _NoBar(iterable if iterable is not None else ())
    from tqdm.auto import tqdm

    return tqdm(iterable, total=total, initial=initial, desc=desc, unit=unit,
                dynamic_ncols=True, leave=leave)


def _adapter_skills(adapter: Any) -> list[Any] | None:
    """The adapter's executable skills in high-level action order (its ``skills``), or None."""
    skills = optional_member(adapter, "skills", "HRLAdapter")
    return None if skills is None else list(skills)


# ---------------------------------------------------------------------- entry points
def parse_budget_overrides(items: list[str] | None) -> dict[str, Any]:
    """``["iterations=5", "skill_training.iterations=2"]`` -> nested override dict.

    ``iterations`` and ``steps_per_iteration`` address ``budget``; any other key addresses the
    spec field of that (dotted) path, e.g. ``checkpoint_every=5`` or ``adapter.num_envs=8``.
    """
    import yaml

    overrides: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise RunError(f"--set {item!r}: expected KEY=VALUE, e.g. --set iterations=20")
        key, raw = item.split("=", 1)
        path = key.strip().split(".")
        if not all(part.strip() for part in path):
            raise RunError(f"--set {item!r}: {key!r} is not a field path (e.g. adapter.num_envs)")
        if len(path) == 1 and path[0] in BUDGET_KEYS:
            path = ["budget", path[0]]
        node = overrides
        for part in path[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise RunError(f"--set {item!r}: {part!r} was given a value already")
        try:
            node[path[-1]] = yaml.safe_load(raw)
        except yaml.YAMLError as exc:
            problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
            raise RunError(f"--set {item!r}: the value {raw!r} is not valid YAML ({problem}); "
                           "quote lists and mappings in full, e.g. --set 'decision_rule."
                           "iterations=[10, 40]'") from None
    return overrides


#: what ``--resume`` may change: how long the run goes on and how often it checkpoints
RESUMABLE_CHANGES = ("budget.iterations", "checkpoint_every")


def _flat_keys(overrides: dict, prefix: str = "") -> list[str]:
    keys = []
    for key, value in overrides.items():
        path = f"{prefix}{key}"
        keys += _flat_keys(value, path + ".") if isinstance(value, dict) else [path]
    return keys


def _iterations_done(out_dir: Path) -> int | None:
    """Iterations done according to the newest readable checkpoint (None: none readable)."""
    for path in checkpoint_candidates(out_dir):
        try:  # JSON (a pickled runner state is not read: the resume refuses it)
            return int(read_runner_state(path / RUNNER_STATE).next_iteration)
        except Exception:  # noqa: BLE001, S112 - damaged: the resume itself reports it
            continue
    return None


def _check_resume_overrides(out_dir: Path, overrides: list[dict]) -> None:
    """Refuse, before anything is loaded, a change a resumed run cannot honour."""
    changed = [key for layer in overrides for key in _flat_keys(layer)]
    refused = [key for key in changed if key not in RESUMABLE_CHANGES]
    if refused:
        raise RunError(
            f"--resume {out_dir}: {', '.join(refused)} cannot change when a run is resumed (it "
            "would no longer be the run that was started); only "
            f"{' and '.join(RESUMABLE_CHANGES)} can. Start a new run (another --out) to use "
            "other settings"
        )


def prepare_run(
    spec_path: str | Path | None,
    *,
    seed: int | None = None,
    out: str | None = None,
    budget: list[str] | None = None,
    resume: str | None = None,
    show_progress: bool = True,
    overrides: list[dict] | None = None,
) -> Run:
    """Load and validate the spec, choose the run directory, and build the :class:`Run`.

    ``budget`` are ``KEY=VALUE`` items (``asa run --set``), ``overrides`` layers of nested
    overrides applied before them (an experiment's). New runs write the resolved spec to
    ``DIR/spec.yaml`` only after the spec validated and the components were built, so a bad
    spec leaves nothing behind.
    """
    from asa_plugin.spec.models import dump_resolved, load_spec, resolve_output_dir

    layers = list(overrides or [])
    cli = parse_budget_overrides(budget)
    if seed is not None:
        cli["seed"] = seed
    layers.append(cli)
    overrides = [layer for layer in layers if layer]
    if resume:
        out_dir = Path(resume)
        resolved = out_dir / "spec.yaml"
        if not out_dir.is_dir():  # not locked: the lock would create the folder
            raise RunError(f"--resume {out_dir}: {resolved} not found; is this an asa run directory?")
        with _run_lock(out_dir):  # before reading: a live run may be writing the folder
            if not resolved.exists():
                raise RunError(f"--resume {out_dir}: {resolved} not found; is this an asa run "
                               "directory?")
            _check_resume_overrides(out_dir, overrides)
            spec, _ = load_spec(resolved, overrides=overrides or None)
            done = _iterations_done(out_dir)
            if done is not None and spec.budget.iterations < done:
                raise RunError(
                    f"--resume {out_dir}: budget.iterations {spec.budget.iterations} is below the "
                    f"{done} iterations the run has done; a budget can only be extended"
                )
            run = _build_run(spec, out_dir, resolved, show_progress)
            if overrides:  # a longer budget is part of the run from now on (a later resume keeps it)
                atomic_write_text(resolved, dump_resolved(spec))
        return run
    if spec_path is None:
        raise RunError("asa run needs a SPEC.yaml (or --resume DIR)")
    spec, _ = load_spec(spec_path, overrides=overrides or None)
    out_dir = resolve_output_dir(spec, out)
    run = _build_run(spec, out_dir, spec_path, show_progress)  # reads nothing of out_dir
    with _run_lock(out_dir):  # before reading or writing it: a live run may be writing there
        if checkpoint_candidates(out_dir) or any((out_dir / name).exists() for name in CHECKPOINTS):
            raise RunError(
                f"{out_dir} already holds a run; continue it with `asa run --resume {out_dir}`, "
                "or pick another directory with --out"
            )
        removed = clear_for_restart(out_dir)  # a run stopped before its first checkpoint
        if removed and show_progress:
            print(f"{out_dir}: starting over the run stopped there before its first checkpoint "
                  f"(removed the {len(removed)} files it wrote)", file=sys.stderr, flush=True)
        atomic_write_text(out_dir / "spec.yaml", dump_resolved(spec))
    return run


@contextmanager
def _run_lock(out_dir: Path) -> Iterator[None]:
    """Take ``out_dir``'s run lock (:class:`RunError` when a live process holds it); the block
    runs holding it. On success it stays held for :meth:`Run.run`, which releases it at the end;
    if the block raises, a lock this call took is released."""
    try:
        took = lock_run_dir(out_dir)
    except RunLockedError as exc:
        raise RunError(str(exc)) from None
    try:
        yield
    except BaseException:
        if took:
            unlock_run_dir(out_dir)
        raise


def check_run_spec(path: str | Path, overrides: list[dict] | None = None,
                   where: str | None = None) -> Any:
    """Validate a run spec and build its components (what ``asa validate`` does for a run
    spec): every problem a run would meet before its first iteration, as :class:`SpecError`
    lines. Nothing is written. Returns the validated spec."""
    import tempfile

    from asa_plugin.spec.models import load_spec

    spec, _ = load_spec(path, overrides=overrides or None)
    with tempfile.TemporaryDirectory() as tmp:
        run = _build_run(spec, Path(tmp) / "run", path, show_progress=False)
        close = getattr(getattr(run.adapter, "vec_env", None), "close", None)
        if callable(close):
            close()
    return spec


def _build_run(spec: Any, out_dir: Path, spec_path: str | Path, show_progress: bool) -> Run:
    """``Run(...)``; a section that cannot be built is reported as ``file:LINE section: ...``."""
    from asa_plugin.spec.models import SpecError, section_line

    try:
        return Run(spec, out_dir, show_progress=show_progress)
    except BuildError as exc:
        line = section_line(spec_path, exc.section)
        raise SpecError([f"{spec_path}:{line} {exc}"]) from None
