"""Spec: the YAML file of a run. ``models`` holds the strict pydantic models (no coercion, no
inf/nan, bounded ints) with a section per role whose ``kind`` picks a registered strategy,
loading with override layers (``--set``) and the resolved spec a run writes; ``diagnostics`` turns
a validation error into ``file:LINE path: message`` lines with a did-you-mean (``asa validate``);
``types`` holds the field types strategy parameters share (``LayerSizes``). Pydantic only: no
numpy, torch or SB3.

``from asa_plugin.spec import load_spec`` imports the module on first access.
"""

from asa_plugin.lazy import lazy_exports

__all__ = ["SpecError", "load_spec"]

__getattr__, __dir__ = lazy_exports(__name__, {
    "load_spec": "models", "SpecError": "models"
})
