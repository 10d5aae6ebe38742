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

import json
import random
import time
from pathlib import Path
from typing import Any

import numpy as np

from asa_plugin.contracts.boundary import PluginOutputError
from asa_plugin.contracts.checking import ContractError, check_iteration, check_members
from asa_plugin.contracts.protocols import optional_member
from asa_plugin.contracts.records import Candidate
from asa_plugin.detection.decision import policy_entropy
from asa_plugin.errors import AsaError
from asa_plugin.plugins.registry import PluginError, did_you_mean
from asa_plugin.run.adding import RunSkillAdding
from asa_plugin.run.checkpoints import (
    RunnerState,
)
from asa_plugin.run.failures import BuildError, RunError, plugin_failure
from asa_plugin.run.progress import _progress_bar
from asa_plugin.run.provenance import record_provenance
from asa_plugin.run.recording import RunRecording
from asa_plugin.run.saving import RunCheckpoints
from asa_plugin.run.summary import format_timings
from asa_plugin.spec.types import fill_skill_cap
from asa_plugin.storage.files import (
    RunLockedError,
    atomic_write_text,
    is_resource_fault,
    lock_run_dir,
    name_path,
    unlock_run_dir,
)


def seed_everything(seed: int) -> None:
    """Seed Python, numpy's legacy global RNG and torch (components use their own Generators)."""
    import torch

    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)


class Run(RunCheckpoints, RunRecording, RunSkillAdding):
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
        #: the columns of this run's metrics.csv (an earlier version's layout when resumed)
        self._metric_columns: list[str] | None = None
        seed_everything(spec.seed)

        build = self._build
        #: what the host passes to factories; the role table says which role takes which
        self._host: dict[str, Any] = {"seed": spec.seed,
                                      "steps_per_iteration": spec.budget.steps_per_iteration}
        self.suite = self._host["suite"] = build("env")
        self.adapter = build("adapter")
        self.skill_cap = optional_member(self.adapter, "skill_cap", "HRLAdapter") or \
            optional_member(self.suite, "skill_cap", "EnvSuite")
        self.detector = build("detector", self._with_skill_cap("detector"))
        self.decision_rule = build("decision_rule")
        set_run_length = optional_member(self.decision_rule, "set_run_length", "DecisionRule")
        if set_run_length is not None:
            set_run_length(spec.budget.iterations)
        self._check_required_metrics()
        self.integrator = build("integrator")
        self.skill_factory = build("skill_factory")
        ref = spec.reference_skill
        if ref is not None:
            names = sorted(self.suite.reference_skills())
            if ref.name not in names:
                raise BuildError("reference_skill.name", (
                    f"the env suite {spec.env.kind!r} has no reference skill {ref.name!r}"
                    f"{did_you_mean(ref.name, names)} (known: {', '.join(names)})"))
        if spec.retire_unused is not None and optional_member(
                self.adapter, "retire_skill", "HRLAdapter") is None:
            raise BuildError("retire_unused", (
                f"the adapter {spec.adapter.kind!r} has no retire_skill(index), so it cannot "
                "mask a skill the high level stopped using: remove retire_unused, or use an "
                "adapter that offers it (the bundled options adapter does)"))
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

    def _build(self, role: str, config: Any = None) -> Any:
        """``registry.build`` of ``role`` from ``config`` (default: the role's spec section)
        with the host arguments the role table lists for the role; a factory's refusal
        (ValueError, TypeError, ImportError...) becomes a :class:`BuildError` naming the spec
        section."""
        record = self.registry.role(role)
        section = record.spec_field
        config = getattr(self.spec, section) if config is None else config
        try:
            return self.registry.build(role, config, **record.host_kwargs(self._host))
        except AsaError:
            raise
        except (ValueError, TypeError, ImportError, KeyError, AssertionError) as exc:
            raise BuildError(section, f"{type(exc).__name__}: {exc}" if not str(exc) else str(exc)
                             ) from exc

    def _with_skill_cap(self, section: str) -> Any:
        """The spec's ``section`` with its step limits that say ``skill_cap`` filled in with
        the run's skill cap (a ``t_max`` reference was resolved when the spec validated)."""
        try:
            return fill_skill_cap(getattr(self.spec, section), self.skill_cap, section)
        except ValueError as exc:
            raise RunError(str(exc)) from None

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
                                    require_states=bool(optional_member(
                                        self.decision_rule, "needs_states", "DecisionRule")))
                self._time_adapter(metrics, trained_at - started)
                batch.iteration = iteration
                added_share = self._record_usage(iteration, batch)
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
                ref = spec.reference_skill
                if ref is not None and ref.at_iteration == iteration:
                    self._add_reference_skill(iteration, candidates)

                self.state.wall_time += time.perf_counter() - started
                self.state.low_level_steps += int(metrics.get("low_level_steps", 0))
                row = {
                    **metrics,
                    "iteration": iteration,
                    "n_skills": self.adapter.n_skills,
                    "added_skill_share": round(added_share, 6),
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


