"""What the HiPPO benchmarks (``bench_hippo.py``, ``bench_hippo_update.py``) share: the load
line printed next to every figure, the adapter module of an earlier commit loaded from git
next to the current one, and adapters built from a HiPPO spec file."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
SPEC = REPO / "examples" / "coin_gatherer_hippo.yaml"


def load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f} {five:.2f} {fifteen:.2f} (2 cores)"


def hippo_at(commit: str, name: str) -> Any:
    """``adapters/hippo.py`` at ``commit`` as a module registered as ``name``."""
    text = subprocess.run(
        ["git", "show", f"{commit}:adapters/hippo.py"], cwd=REPO, check=True,
        capture_output=True, text=True,
    ).stdout
    path = Path(tempfile.mkdtemp(prefix=f"{name}_")) / f"{name}.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def spec_settings(path: Path = SPEC) -> tuple[Any, dict[str, Any], dict[str, Any]]:
    """(suite, adapter params, budget) of a HiPPO spec file."""
    import yaml

    from asa_plugin.plugins.registry import get_registry

    raw = yaml.safe_load(path.read_text())
    suite = get_registry().build("env", dict(raw["env"]))
    params = {k: v for k, v in raw["adapter"].items() if k != "kind"}
    return suite, params, dict(raw["budget"])


def make(module: Any, path: Path = SPEC, seed: int = 0, **overrides: Any) -> Any:
    """``module.HippoAdapter`` at the settings of the spec file ``path``, ``overrides`` applied."""
    suite, params, budget = spec_settings(path)
    params.update(overrides)
    return module.HippoAdapter(
        suite, seed=seed, steps_per_iteration=budget["steps_per_iteration"], **params
    )
