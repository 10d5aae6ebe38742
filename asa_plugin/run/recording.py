"""What a run writes as it goes: events (``events.jsonl``, strict JSON), a row of ``metrics.csv`` per iteration, TensorBoard scalars, log lines, and the time each phase took."""

from __future__ import annotations

import csv
import sys
from typing import Any

import numpy as np

from asa_plugin.run.logs import METRIC_FIELDS, event_line, metric_fields
from asa_plugin.storage.files import (
    name_path,
)


class RunRecording:
    """The recording half of :class:`~asa_plugin.run.loop.Run` (a mixin: it works on the run's attributes)."""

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
        if new or self._metric_columns is None:  # a resumed run: its file's layout, read once
            self._metric_columns = METRIC_FIELDS if new else metric_fields(path)
        fields = self._metric_columns
        try:
            with open(path, "a", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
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
