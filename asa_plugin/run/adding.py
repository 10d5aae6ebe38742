"""Integrate: adding a skill to the running hierarchy. For the chosen candidate the normaliser phi is fitted, the reward and the new skill's stop function are built, the skill factory trains the skill and the adapter integrates it with the integrator; a reference skill (an experiment's upper bound) is added the same way without training."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from asa_plugin.contracts.protocols import TrainedSkill, optional_member, skill_names
from asa_plugin.plugins.registry import PluginError
from asa_plugin.run.failures import RunError
from asa_plugin.run.progress import _progress_bar
from asa_plugin.spec.types import fill_skill_cap


class RunSkillAdding:
    """The skill-adding part of :class:`~asa_plugin.run.loop.Run` (a mixin: it works on the run's attributes)."""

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
        try:
            stop_spec = fill_skill_cap(self.spec.stop_function, self.skill_cap, "stop_function")
        except ValueError as exc:
            raise RunError(str(exc)) from None
        stop_function = self.registry.build("stop_function", stop_spec, context=stop_context)
        name = f"asa_{self.state.n_added + 1}"
        curve: list[dict[str, float]] = []

        budget = optional_member(self.skill_factory, "iterations", "SkillFactory")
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
        integration = dict(optional_member(self.integrator, "last_fit", "Integrator"))
        skill_index = self.adapter.n_skills - 1
        self._hook("asa_skill_integrated", iteration=iteration, skill_index=skill_index, candidate=chosen)
        self.state.n_added += 1
        self.state.added_skills.append(
            {"iteration": iteration, "name": name, "skill_index": skill_index, **chosen.summary()}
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
            **({"integration": integration} if integration else {}),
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
        self.state.added_skills.append({"iteration": iteration, "name": ref.name,
                                        "skill_index": self.adapter.n_skills - 1})
        self._event(
            "skill_added", iteration, name=ref.name, skill_index=self.adapter.n_skills - 1,
            source="reference",
        )

    # ------------------------------------------------------------------ adoption and retiring
    def _added_indices(self) -> list[int]:
        """The high-level action index of every skill added so far, in order (entries of a
        checkpoint written before they were recorded: the last ``n_added`` indices)."""
        added = self.state.added_skills or []
        first = self.adapter.n_skills - len(added)
        return [int(a.get("skill_index", first + k)) for k, a in enumerate(added)]

    def _record_usage(self, iteration: int, batch: Any) -> float:
        """Log each added skill's share of the batch's decisions (a ``skill_usage`` event) and
        retire those unused for ``retire_unused.iterations`` iterations; returns the shares'
        sum (the ``added_skill_share`` column; 0.0 before any addition)."""
        from asa_plugin.run.adoption import decision_shares

        added = self.state.added_skills or []
        if not added:
            return 0.0
        indices = self._added_indices()
        shares = decision_shares(batch, indices)
        self._event("skill_usage", iteration,
                    shares={a["name"]: round(shares[i], 6) for a, i in zip(added, indices)})
        retire = self.spec.retire_unused
        if retire is not None:
            for entry, index in zip(added, indices):
                if entry.get("retired_at") is not None:
                    continue
                unused = shares[index] < retire.below_share
                entry["unused_streak"] = entry.get("unused_streak", 0) + 1 if unused else 0
                if entry["unused_streak"] >= retire.iterations:
                    self._retire(iteration, entry, index, retire)
        return float(sum(shares.values()))

    def _retire(self, iteration: int, entry: dict[str, Any], index: int, retire: Any) -> None:
        retire_skill = optional_member(self.adapter, "retire_skill", "HRLAdapter")
        if retire_skill is None:  # prepare refuses this; an adapter that lost the member
            raise RunError(f"retire_unused is set, but the adapter {type(self.adapter).__name__} "
                           "has no retire_skill(index); remove retire_unused from the spec")
        retire_skill(index)
        entry["retired_at"] = iteration
        reason = (f"its share of the high level's decisions stayed below {retire.below_share:g} "
                  f"for {retire.iterations} iterations")
        self._event("skill_retired", iteration, name=entry["name"], skill_index=index,
                    added_at=entry["iteration"], reason=reason)
        self._log(f"iteration {iteration}: retired skill {entry['name']} (high-level action "
                  f"{index}, added after iteration {entry['iteration']}): {reason}")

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


def _adapter_skills(adapter: Any) -> list[Any] | None:
    """The adapter's executable skills in high-level action order (its ``skills``), or None."""
    skills = optional_member(adapter, "skills", "HRLAdapter")
    return None if skills is None else list(skills)
