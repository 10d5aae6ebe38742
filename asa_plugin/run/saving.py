"""Saving and loading a run's checkpoints: the runner's state, the adapter's and strategies' states, the logs' copies and the integrity record, written atomically so that a crash leaves at least one complete checkpoint; weights checked finite after each update and before a checkpoint; a resume from the newest loadable checkpoint."""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

from asa_plugin.contracts.boundary import networks, non_finite_parameters
from asa_plugin.contracts.protocols import optional_member
from asa_plugin.plugins.registry import PluginError
from asa_plugin.run.checkpoints import (
    CHECKPOINT,
    RESUMABLE_CHANGES,
    RUNNER_STATE,
    CheckpointRefused,
    RunnerState,
    check_checkpoint,
    checkpoint_candidates,
    pickled_files,
    read_runner_state,
    write_record,
    write_runner_state,
)
from asa_plugin.run.failures import RunError, _damage
from asa_plugin.run.logs import (
    checked_logs,
    restore_logs,
    save_log_copies,
)
from asa_plugin.storage.files import (
    read_back,
)
from asa_plugin.storage.plain_data import NotPlainData


def _first_of(bad: list[str]) -> str:
    """The first non-finite parameter of ``non_finite_parameters`` and how many more there are."""
    more = f" (and {len(bad) - 1} more parameter(s))" if len(bad) > 1 else ""
    return bad[0] + more


class RunCheckpoints:
    """The checkpoint half of :class:`~asa_plugin.run.loop.Run` (a mixin: it works on the run's attributes)."""

    # ------------------------------------------------------------------ files
    @property
    def checkpoint_dir(self) -> Path:
        return self.out_dir / CHECKPOINT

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
        self.adapter = self.registry.build(
            "adapter", spec.adapter, **self.registry.role("adapter").host_kwargs(self._host))
        self.decision_rule = self.registry.build("decision_rule", spec.decision_rule)
        set_run_length = optional_member(self.decision_rule, "set_run_length", "DecisionRule")
        if set_run_length is not None:
            set_run_length(spec.budget.iterations)
        self.state = RunnerState(added_skills=[], timings={})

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
