"""Benchmark: peak memory of reading a single-line trajectory file, the old way and the new.

One trajectory on one line (``--steps`` high-level steps, 2 observation values each with 4
decimals, as in the bundled sample; about 18 bytes of text per step, 60 MB by default) is
written to a temporary file, then read in separate processes, side by side in one run:

* ``old parse``: each line decoded whole and parsed by ``json`` into Python lists of numbers,
  then turned into arrays (``asa_plugin.detection.trajectory_files._parse_line``, how every line was read
  before long lines were read in pieces);
* ``new parse``: :func:`asa_plugin.detection.trajectory_files.load_trajectories_jsonl` (a line longer than
  ``LONG_LINE`` characters is parsed a piece of whole rows at a time into arrays allocated
  once);
* ``asa detect``: the whole command (``--top 3``) on the file, as a user runs it;
* ``baseline``: the interpreter with numpy and ``asa_plugin.detection.trie`` imported, nothing read.

Peak resident memory (each child's ``VmHWM``, Linux) is printed with its ratio to the file
size, raw and with the baseline taken off, and the wall time of each. The file is deleted at
the end.

``python benchmarks/bench_detect_memory.py [--steps 3300000] [--seed 0]``
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

OLD_PARSE = """
import sys
from asa_plugin.detection.trajectory_files import _parse_line
path, kept, first = sys.argv[1], [], None
with open(path, "rb") as f:
    for number, raw in enumerate(f, start=1):
        text = raw.decode("utf-8-sig" if number == 1 else "utf-8").rstrip("\\r\\n")
        if not text.strip():
            continue
        skills, observations = _parse_line(text, f"{path}:{number}", first, None)
        first = first or (observations.shape[1], number)
        kept.append((skills, observations))
print(sum(len(s) for s, _ in kept))
"""
NEW_PARSE = """
import sys
from asa_plugin.detection.trajectory_files import load_trajectories_jsonl
print(sum(len(t) for t in load_trajectories_jsonl(sys.argv[1])))
"""
BASELINE = "import asa_plugin.detection.trie"
DETECT = """
import sys
from asa_plugin.cli import main
sys.exit(main(["detect", sys.argv[1], "--top", "3"]))
"""


def write_single_line(path: Path, steps: int, seed: int) -> None:
    """One trajectory of ``steps`` skills over 10 (the sequence 2 2 5 8 8 planted every 37
    steps) and ``steps + 1`` observations of 2 values with 4 decimals, on one line."""
    rng = np.random.default_rng(seed)
    skills = rng.integers(10, size=steps)
    for start in range(0, steps - 5, 37):
        skills[start:start + 5] = (2, 2, 5, 8, 8)
    observations = np.round(rng.random((steps + 1, 2)) * 2, 4)
    with open(path, "w") as f:
        f.write('{"skills": [' + ",".join(map(str, skills.tolist())) + '], "observations": [')
        block = 200_000
        for i in range(0, steps + 1, block):
            rows = observations[i:i + block].tolist()
            f.write(",".join(f"[{a!r},{b!r}]" for a, b in rows))
            if i + block < steps + 1:
                f.write(",")
        f.write("]}\n")


#: run first in each child: at exit it reports the peak resident memory of its own address
#: space (``VmHWM``); ``ru_maxrss`` would not do, as it counts the parent's memory at the fork
REPORT = """
import atexit, os

def _report():
    with open("/proc/self/status") as f:
        kib = next(line.split()[1] for line in f if line.startswith("VmHWM:"))
    os.write(2, f"\\nVmHWM {kib}\\n".encode())

atexit.register(_report)
"""


def peak_rss(code: str, path: Path) -> tuple[float, float, str]:
    """``(peak resident MiB, wall seconds, stdout)`` of ``python -c code path``, run alone."""
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", REPORT + code, str(path)], capture_output=True,
                          text=True, check=False)
    seconds = time.perf_counter() - started
    if done.returncode != 0:
        raise RuntimeError(f"{code.strip().splitlines()[-1]} failed:\n{done.stderr}")
    kib = int(done.stderr.rsplit("VmHWM ", 1)[1].split()[0])
    return kib / 1024, seconds, done.stdout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3_300_000,
                        help="high-level steps of the one trajectory (about 18 bytes each)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "single_line.jsonl"
        write_single_line(path, args.steps, args.seed)
        size = path.stat().st_size / 2**20
        print(f"file: one trajectory of {args.steps:,} steps on one line, {size:.1f} MiB")
        print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        base, _, _ = peak_rss(BASELINE, path)
        results = {}
        for name, code in (("old parse", OLD_PARSE), ("new parse", NEW_PARSE),
                           ("asa detect", DETECT)):
            results[name] = peak_rss(code, path)
        steps = {results[n][2].strip() for n in ("old parse", "new parse")}
        assert steps == {str(args.steps)}, steps  # both read the whole trajectory
        print(f"{'':12} {'peak MiB':>9} {'x file':>7} {'x file net':>11} {'seconds':>8}")
        print(f"{'baseline':12} {base:9.0f} {base / size:7.2f} {'':>11} {'':>8}")
        for name, (peak, seconds, _) in results.items():
            print(f"{name:12} {peak:9.0f} {peak / size:7.2f} {(peak - base) / size:11.2f} "
                  f"{seconds:8.1f}")
        old, new = results["old parse"][0], results["new parse"][0]
        print(f"old / new parse peak: {old / new:.2f}x (net of the baseline: "
              f"{(old - base) / (new - base):.2f}x)")
        print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
