"""Dataset on disk (zarr), training windows and normalisation statistics.

Exports load lazily so that a collection process that only writes data does not import torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "DatasetReader": "spacedex.data.reader",
    "DatasetWriter": "spacedex.data.writer",
    "SequenceDataset": "spacedex.data.sequence",
    "window_indices": "spacedex.data.sequence",
    "compute_stats": "spacedex.data.stats",
    "load_stats": "spacedex.data.stats",
    "save_stats": "spacedex.data.stats",
    "SCHEMA_VERSION": "spacedex.data.schema",
    "frame_spec": "spacedex.data.schema",
    "is_recovery": "spacedex.data.schema",
    "validate_episode_meta": "spacedex.data.schema",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'spacedex.data' has no attribute {name!r}")
