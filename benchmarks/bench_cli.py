"""Start-up time of the ``asa`` commands that should answer at once, side by side with a commit.

Each command runs in a fresh interpreter, the way the ``asa`` console script starts
(``from asa_plugin.cli import main``), with its output discarded:

* ``validate (one field wrong)``: ``asa validate`` of ``examples/coin_gatherer.yaml`` with
  ``reward.eps: -0.1`` (the spec fails validation; nothing is built);
* ``plugins``, ``schema``, ``detect --sample``.

Wall time is the median of ``--repeats`` runs, with the fastest run beside it; CPU time (user +
system of the child, median) is printed too because it moves less with the load of a shared
machine, and ``python -c pass`` is timed alongside as the interpreter's own start-up under the
same load (the floor no command can go below). With ``--baseline COMMIT``
the same commands also run on that commit's tree (``git archive``, laid out as the installed
package: ``adapters/`` and ``envs/`` inside ``asa_plugin/``; the entry points are the installed
ones, which name the same modules), interleaved run by run with the working tree, so a load
change hits both alike; the ratio is baseline / now.

Run: ``python benchmarks/bench_cli.py [--repeats 5] [--baseline 798d3d0]``; other benchmarks call
:func:`bench_cli`.
"""

from __future__ import annotations

import argparse
import io
import os
import resource
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent

#: what ``asa`` runs: the console script's entry point, argv from the command line
LAUNCH = "import sys; from asa_plugin.cli import main; sys.exit(main(sys.argv[1:]))"

#: the start-up target of these commands (issue 27)
TARGET_SECONDS = 0.5


def one_field_wrong_spec(folder: Path) -> Path:
    """``examples/coin_gatherer.yaml`` with one invalid field (``reward.eps: -0.1``)."""
    raw = yaml.safe_load((ROOT / "examples" / "coin_gatherer.yaml").read_text(encoding="utf-8"))
    raw["reward"] = {**raw.get("reward", {"kind": "hypercube"}), "eps": -0.1}
    path = folder / "one_field_wrong.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False), encoding="utf-8")
    return path


def commands(spec: Path) -> dict[str, list[str]]:
    """Label -> ``asa`` arguments of every timed command."""
    return {
        "validate (one field wrong)": ["validate", str(spec)],
        "plugins": ["plugins"],
        "schema": ["schema"],
        "detect --sample": ["detect", "--sample"],
    }


def checkout(commit: str, folder: Path) -> Path:
    """``commit``'s tree under ``folder``, laid out as the installed package; returns its root."""
    archive = subprocess.run(["git", "archive", "--format=tar", commit], cwd=ROOT, check=True,
                             capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(folder, filter="data")
    for part in ("adapters", "envs"):
        (folder / part).rename(folder / "asa_plugin" / part)
    return folder


def time_command(args: list[str] | None, tree: Path | None) -> tuple[float, float]:
    """``(wall, cpu)`` seconds of one ``asa ARGS`` in a fresh interpreter (``None``: of
    ``python -c pass``); ``tree``: run that checkout instead of the working tree (first on
    ``sys.path``, and the working directory)."""
    env = dict(os.environ)
    cwd = ROOT
    if tree is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(tree), env.get("PYTHONPATH", "")]).rstrip(
            os.pathsep)
        cwd = tree
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.perf_counter()
    argv = [sys.executable, "-c", "pass"] if args is None else [sys.executable, "-c", LAUNCH,
                                                                 *args]
    done = subprocess.run(argv, check=False, cwd=cwd,
                          env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - started
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode not in (0, 2):  # 2: the user error validate must report
        raise RuntimeError(f"asa {' '.join(args or [])} failed ({done.returncode}): "
                           f"{done.stderr}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def bench_cli(repeats: int = 5, baseline: str | None = None,
              out: Callable[[str], None] = print) -> dict[str, dict[str, float]]:
    """Time the commands (median of ``repeats``), interleaved with ``baseline``'s if given.

    Returns ``{label: {"wall": s, "best": s, "cpu": s[, "baseline_wall": s, "baseline_cpu": s]}}``
    (medians; ``best``: the fastest run), with the label ``python -c pass`` for the floor.
    """
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        spec = one_field_wrong_spec(folder)
        trees: dict[str, Path | None] = {"now": None}
        if baseline is not None:
            trees["baseline"] = checkout(baseline, folder / "baseline")
        jobs = commands(spec)
        for args in jobs.values():  # warm-up: file caches, byte-code of both trees
            for tree in trees.values():
                time_command(args, tree)
        samples: dict[tuple[str, str], list[tuple[float, float]]] = {
            (label, which): [] for label in jobs for which in trees}
        floor: list[tuple[float, float]] = []
        for r in range(repeats):
            order = list(trees) if r % 2 == 0 else list(reversed(trees))
            floor.append(time_command(None, None))
            for label, args in jobs.items():
                for which in order:
                    samples[label, which].append(time_command(args, trees[which]))
    result: dict[str, dict[str, float]] = {}
    for label in jobs:
        row = {"best": min(s[0] for s in samples[label, "now"])}
        for which in trees:
            key = "" if which == "now" else "baseline_"
            row[key + "wall"] = statistics.median(s[0] for s in samples[label, which])
            row[key + "cpu"] = statistics.median(s[1] for s in samples[label, which])
        result[label] = row
    floor_row = {"wall": statistics.median(s[0] for s in floor), "best": min(s[0] for s in floor),
                 "cpu": statistics.median(s[1] for s in floor)}
    load = os.getloadavg()
    out(f"asa start-up, median of {repeats} runs each"
        + (f", interleaved with {baseline}" if baseline else "")
        + f"; load {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; target <= {TARGET_SECONDS} s wall")
    header = f"{'command':28s} {'wall':>7s} {'best':>7s} {'cpu':>7s}"
    if baseline:
        header += f" {'base wall':>10s} {'base cpu':>9s} {'wall ratio':>11s}"
    out(header)
    for label, row in result.items():
        line = f"{label:28s} {row['wall']:6.2f}s {row['best']:6.2f}s {row['cpu']:6.2f}s"
        if baseline:
            line += (f" {row['baseline_wall']:9.2f}s {row['baseline_cpu']:8.2f}s "
                     f"{row['baseline_wall'] / row['wall']:10.1f}x")
        out(line + ("" if row["wall"] <= TARGET_SECONDS else "  (over the target)"))
    out(f"{'python -c pass (the floor)':28s} {floor_row['wall']:6.2f}s {floor_row['best']:6.2f}s "
        f"{floor_row['cpu']:6.2f}s")
    result["python -c pass"] = floor_row
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--baseline", metavar="COMMIT",
                        help="also time this commit's tree, interleaved (e.g. 798d3d0)")
    args = parser.parse_args()
    bench_cli(args.repeats, args.baseline)


if __name__ == "__main__":
    main()
