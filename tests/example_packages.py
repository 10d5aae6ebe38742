"""Install a package (one of the example packages under examples/, or one a documentation page
spells out) the way a user would, but hermetically: into a temporary target directory put on
sys.path, then removed again with its modules."""

from __future__ import annotations

import shutil
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from asa_plugin.plugins.registry import reset_registry

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@contextmanager
def installed_package(source: Path, target: Path, module_prefix: str) -> Iterator[Path]:
    """pip-install the package folder ``source`` into ``target`` (no dependencies, no index),
    put ``target`` first on ``sys.path`` with a fresh plugin registry and yield it; afterwards
    take it off ``sys.path``, forget the modules whose names start with ``module_prefix``, reset
    the registry and remove ``target``."""
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
         "--no-index", "--target", str(target), str(source)],
        check=True, capture_output=True, text=True,
    )
    sys.path.insert(0, str(target))
    reset_registry()
    try:
        yield target
    finally:
        sys.path.remove(str(target))
        for name in [m for m in sys.modules if m.startswith(module_prefix)]:
            del sys.modules[name]
        reset_registry()
        shutil.rmtree(target, ignore_errors=True)


def installed_example(tmp_path_factory, folder: str, module_prefix: str) -> Iterator[Path]:
    """Generator for a fixture: pip-install ``examples/folder`` (copied, so the source tree
    stays clean) into a target dir, yield it, then undo the installation."""
    root = tmp_path_factory.mktemp(folder)
    source = root / "src"
    shutil.copytree(EXAMPLES / folder, source,
                    ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    try:
        with installed_package(source, root / "site", module_prefix) as target:
            yield target
    finally:
        shutil.rmtree(root, ignore_errors=True)
