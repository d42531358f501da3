"""Loading and saving IAG weights: the authors' published files and our own.

The one place that knows about checkpoint files. A checkpoint is a plain
dict saved with ``torch.save``:

- published: ``{'model': state_dict, 'optimizer': ..., 'Epoch': int}``;
- ours: the same keys, plus ``'config'`` (the :class:`IAGConfig` as a dict)
  and optionally ``'train_config'``, ``'step'``, ``'rng'`` and ``'metrics'``,
  so the authors' code reads ours too.

Files are always read with ``torch.load(weights_only=True)``: a file that
carries pickled code is refused, never executed.
"""

from __future__ import annotations

import logging
import pickle
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from iag.atomic import atomic_path, deferred_interrupt
from iag.errors import CheckpointError, InputError
from iag.network.model import IAG, IAGConfig

__all__ = [
    "load_model", "read_checkpoint", "read_state_dict", "load_weights", "strip_ddp_prefix", "weight_mismatches",
    "save_checkpoint", "checkpoint_config",
]

log = logging.getLogger(__name__)

# Keys of the published files that the network never uses (ResNet-18's classifier).
_UNUSED_PUBLISHED = ("img_encoder.model.fc.",)


def _load_file(path: str | Path) -> Any:
    """The object in a file written by ``torch.save``, read with ``weights_only=True``; the one ``torch.load``."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(path, "no such checkpoint file")
    try:
        with open(path, "rb") as handle:
            magic = handle.read(4)
    except OSError as exc:
        raise CheckpointError(path, f"cannot read: {exc.strerror or exc}") from None
    # torch.save writes a zip archive ("PK\x03\x04"); very old files are a bare pickle (0x80).
    if not (magic.startswith(b"PK") or magic[:1] == b"\x80"):
        raise CheckpointError(path, "not a PyTorch checkpoint (expected a file written by torch.save)")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise CheckpointError(
            path,
            "refused: the file holds pickled Python objects beyond tensors and plain values "
            f"(it could run code when loaded, so it is never unpickled) [{str(exc).splitlines()[0][:200]}]",
        ) from None
    except Exception as exc:  # a damaged file makes torch raise almost anything (IndexError, KeyError, zip errors, ...)
        raise CheckpointError(
            path, f"not a readable PyTorch checkpoint (truncated or foreign?): {type(exc).__name__}: {str(exc)[:200]}"
        ) from None


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint file safely; raise :class:`CheckpointError` naming the problem."""
    path = Path(path)
    data = _load_file(path)
    if isinstance(data, Mapping) and "model" in data:
        if not isinstance(data["model"], Mapping):
            raise CheckpointError(path, f"'model' is a {type(data['model']).__name__}, expected a state dict")
        return dict(data)
    if isinstance(data, Mapping) and data and all(isinstance(v, torch.Tensor) for v in data.values()):
        return {"model": dict(data)}  # a bare state dict
    raise CheckpointError(path, "expected a dict with a 'model' state dict (the published format) or a state dict")


def checkpoint_config(checkpoint: Mapping[str, Any], path: str | Path = "<checkpoint>") -> IAGConfig:
    """The :class:`IAGConfig` recorded in a checkpoint; the published one when absent."""
    raw = checkpoint.get("config")
    if raw is None:
        return IAGConfig()
    if not isinstance(raw, Mapping):
        raise CheckpointError(path, f"'config' is a {type(raw).__name__}, expected a dict of model settings")
    try:
        return IAGConfig.from_dict(dict(raw))
    except (InputError, TypeError) as exc:
        raise CheckpointError(path, f"bad model config: {exc}") from None


def read_state_dict(path: str | Path) -> dict[str, Any]:
    """A state dict from any ``torch.save`` file (e.g. torchvision's), through the checks of :func:`read_checkpoint`.

    A dict holding a ``"state_dict"`` dict gives that; any other dict is taken as the state dict.
    """
    data = _load_file(path)
    if isinstance(data, Mapping) and "state_dict" in data and isinstance(data["state_dict"], Mapping):
        data = data["state_dict"]
    if not isinstance(data, Mapping):
        raise CheckpointError(path, f"expected a state dict, got {type(data).__name__}")
    return dict(data)


def strip_ddp_prefix(state_dict: Mapping[Any, Any], source: str | Path = "<state dict>") -> dict[str, Any]:
    """``state_dict`` with the ``module.`` prefix that DistributedDataParallel adds removed from its keys."""
    state = {}
    for key, value in state_dict.items():
        if not isinstance(key, str):
            raise CheckpointError(source, f"state dict key {key!r:.60} is a {type(key).__name__}, expected parameter names")
        key = key[len("module."):] if key.startswith("module.") else key  # saved from DDP
        state[key] = value
    return state


def weight_mismatches(
    expected: Mapping[str, torch.Tensor], state: Mapping[str, Any], *, ignored: tuple[str, ...] = (), against: str = "model"
) -> str | None:
    """The one mismatch report: which keys of ``state`` are missing, unexpected or mis-shaped for ``expected``.

    Keys starting with a prefix in ``ignored`` are never unexpected. Returns
    None when ``state`` fits, else a message listing each kind of mismatch
    (at most 12 keys each).
    """
    missing = [k for k in expected if k not in state]
    unexpected = [k for k in state if k not in expected and not k.startswith(ignored)]
    misshaped = [
        f"{k}: file {list(state[k].shape) if isinstance(state[k], torch.Tensor) else type(state[k]).__name__} "
        f"vs {against} {list(expected[k].shape)}"
        for k in expected
        if k in state and (not isinstance(state[k], torch.Tensor) or state[k].shape != expected[k].shape)
    ]
    parts = []
    for label, keys in (("missing", missing), ("unexpected", unexpected), ("mis-shaped", misshaped)):
        if keys:
            shown = ", ".join(keys[:12]) + (f", ... ({len(keys)} in all)" if len(keys) > 12 else "")
            parts.append(f"{len(keys)} {label}: {shown}")
    return "; ".join(parts) or None


def load_weights(model: IAG, state_dict: Mapping[str, torch.Tensor], source: str | Path = "<state dict>") -> None:
    """Copy ``state_dict`` into ``model``; raise :class:`CheckpointError` listing every mismatch."""
    state = strip_ddp_prefix(state_dict, source)
    expected = model.state_dict()
    problems = weight_mismatches(expected, state, ignored=_UNUSED_PUBLISHED)
    if problems:
        raise CheckpointError(source, f"weights do not fit the model {model.config}: {problems}")
    model.load_state_dict({k: state[k] for k in expected}, strict=True)


def load_model(path: str | Path | None = None, *, device: str | torch.device = "cpu") -> IAG:
    """An :class:`IAG` in eval mode on ``device``.

    Args:
        path: a published checkpoint (``IAG_Seen.pt``, ``IAG_Unseen.pt``), one of
            ours (its architecture is read from the file), or None for the
            published architecture with fresh weights.
        device: where the model lives; the caller chooses, CPU always works.
    """
    if path is None:
        model = IAG(IAGConfig())
    else:
        checkpoint = read_checkpoint(path)
        model = IAG(checkpoint_config(checkpoint, path))
        load_weights(model, checkpoint["model"], path)
        log.info("loaded %s (%s)", path, model.config)
    return model.to(device).eval()


def save_checkpoint(
    path: str | Path,
    model: IAG,
    *,
    optimizer: torch.optim.Optimizer | None = None,
    epoch: int = 0,
    **extra: Any,
) -> None:
    """Write a checkpoint in the published format plus our config, atomically.

    ``extra`` entries (scheduler state, step, metrics, train config) must be
    plain values or tensors so that ``weights_only`` loading reads them.
    """
    module = model.module if hasattr(model, "module") else model
    payload: dict[str, Any] = {
        "model": module.state_dict(),
        "optimizer": optimizer.state_dict() if optimizer is not None else {},
        "Epoch": int(epoch),
        "config": module.config.to_dict(),
    }
    payload.update(extra)
    # Ctrl-C waits for the write to finish: the checkpoint is then complete, never a torch error.
    with deferred_interrupt(), atomic_path(path) as tmp, open(tmp, "wb") as handle:
        try:
            torch.save(payload, handle)
        except RuntimeError as exc:
            # torch's zip writer reports a failed write (a full disk) as a RuntimeError;
            # through a Python file the OSError behind it is kept, for atomic_path to report.
            cause = exc.__context__
            while cause is not None and not isinstance(cause, OSError):
                cause = cause.__context__
            if cause is None:
                raise
            raise cause from None
