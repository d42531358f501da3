"""iag: grounding 3D object affordance from 2D interactions in images (IAG, ICCV 2023).

The names below that need torch (the model, the Grounder, loading and saving) are imported
on first use, so that ``import iag.errors`` or ``iag.constants`` stays cheap:
the explorer shows its page before torch has loaded.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from iag.constants import AFFORDANCES, OBJECTS
from iag.errors import CheckpointError, DatasetError, FileFormatError, IagError, InputError, OutputError

if TYPE_CHECKING:
    from iag.network.checkpoint import load_model, save_checkpoint
    from iag.inference import Grounder, Grounding, PreparedCloud, PreparedImage
    from iag.network.model import IAG, IAGConfig, IAGOutput, PointEncoding

__version__ = "0.1.0"

__all__ = [
    "AFFORDANCES", "OBJECTS", "IAG", "IAGConfig", "IAGOutput", "PointEncoding",
    "Grounder", "Grounding", "PreparedCloud", "PreparedImage",
    "load_model", "save_checkpoint",
    "IagError", "InputError", "FileFormatError", "CheckpointError", "DatasetError", "OutputError",
]

# Public names imported on first use, and the module each comes from.
_DEFERRED = {
    "load_model": "iag.network.checkpoint",
    "save_checkpoint": "iag.network.checkpoint",
    "IAG": "iag.network.model",
    "IAGConfig": "iag.network.model",
    "IAGOutput": "iag.network.model",
    "PointEncoding": "iag.network.model",
    "Grounder": "iag.inference",
    "Grounding": "iag.inference",
    "PreparedCloud": "iag.inference",
    "PreparedImage": "iag.inference",
}


def __getattr__(name: str) -> Any:
    """A deferred public name, or a subpackage (``iag.train``) imported on first use."""
    if name in _DEFERRED:
        return getattr(importlib.import_module(_DEFERRED[name]), name)
    if name.startswith("__"):
        raise AttributeError(f"module 'iag' has no attribute {name!r}")
    try:
        return importlib.import_module(f"iag.{name}")
    except ModuleNotFoundError as exc:
        if exc.name != f"iag.{name}":
            raise
        raise AttributeError(f"module 'iag' has no attribute {name!r}") from None


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_DEFERRED))
