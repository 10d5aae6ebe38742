"""The wheel ships exactly one top-level package, with adapters, envs and map data inside."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # builds the wheel with pip

ROOT = Path(__file__).resolve().parents[1]


def test_wheel_contains_only_asa_plugin_with_subpackages_and_data(tmp_path):
    # Build from a copy so the shared source tree gets no build/ or egg-info changes.
    source = tmp_path / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "build", "dist", ".*")
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, source / name)
    for package in ("asa_plugin", "adapters", "envs"):
        shutil.copytree(ROOT / package, source / package, ignore=ignore)
    wheels = tmp_path / "wheels"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
         "--no-index", "-w", str(wheels), str(source)],
        check=True, capture_output=True, text=True,
    )
    [wheel] = list(wheels.glob("asa_plugin-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    top_level = {n.split("/")[0] for n in names if ".dist-info/" not in n}
    assert top_level == {"asa_plugin"}
    for required in ("asa_plugin/__init__.py", "asa_plugin/adapters/__init__.py",
                     "asa_plugin/envs/__init__.py", "asa_plugin/envs/data/coin_gatherer_map.txt",
                     "asa_plugin/envs/data/maze_bot_mazes.txt", "asa_plugin/cli.py"):
        assert required in names, f"{required} missing from {wheel.name}"
    [entry_points] = [n for n in names if n.endswith(".dist-info/entry_points.txt")]
    text = zipfile.ZipFile(wheel).read(entry_points).decode()
    assert "asa = asa_plugin.cli:main" in text
