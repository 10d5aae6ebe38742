"""The code base is ruff-clean (the rules and version pinned by pyproject.toml and constraints.txt)."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # runs ruff in a subprocess

ROOT = Path(__file__).resolve().parent.parent


def test_ruff_finds_nothing():
    if shutil.which("ruff") is None:
        pytest.skip("ruff is not installed (it comes with the [dev] extra)")
    done = subprocess.run(
        [sys.executable, "-m", "ruff", "check", "asa_plugin", "adapters", "envs", "tests",
         "benchmarks", "examples"],
        check=False, cwd=ROOT, capture_output=True, text=True,
    )
    assert done.returncode == 0, done.stdout + done.stderr
