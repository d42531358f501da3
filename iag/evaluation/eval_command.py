"""The whole ``iag-eval`` command: check the inputs before any work, load a checkpoint (the published ones or
ours), evaluate the test pairs and write the results.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from iag.network.checkpoint import checkpoint_config, load_weights, read_checkpoint
from iag.constants import SETTINGS
from iag.data.corrupt import parse_corruption
from iag.data.piad_dataset import PiadDataset
from iag.errors import DatasetError, InputError
from iag.evaluation.eval_files import check_writable_folder, write_results
from iag.evaluation.eval_result import EvalResult
from iag.evaluation.evaluate import evaluate, pick_device
from iag.network.model import IAG
from iag.evaluation.results.keys import file_sha256

__all__ = ["run_evaluation", "load_evaluation_inputs"]


@dataclass
class EvalRun:
    """What :func:`run_evaluation` did: the result, the files written and the settings."""

    result: EvalResult
    files: dict[str, Path]
    info: dict[str, Any] = field(default_factory=dict)
    skipped: int = 0


def load_evaluation_inputs(data: str | Path, setting: str, checkpoint: str | Path, out: str | Path, *,
                           batch_size: int, device: str | torch.device):
    """Check the inputs of an evaluation command before any work, and load its model.

    Returns:
        ``(data, out, checkpoint, ckpt, config, model, device)``: the three
        paths expanded, the checkpoint dict, its :class:`IAGConfig`, the
        :class:`IAG` with its weights in eval mode on ``device``, the device.

    Raises:
        DatasetError, CheckpointError, InputError, OutputError: bad input.
    """
    data = Path(data).expanduser()
    out = Path(out).expanduser()
    checkpoint = Path(checkpoint).expanduser()
    if setting not in SETTINGS:
        raise InputError(f"setting: {setting!r}, expected one of {', '.join(SETTINGS)}")
    if not data.is_dir():
        raise DatasetError(data, "no such folder; expected a PIAD root (holding Seen/ and Unseen/) or a setting folder")
    if out.suffix.lower() != ".json":
        raise InputError(f"out: {out}: expected a .json file name (the CSVs are written beside it)")
    torch_device = pick_device(device)
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise InputError(f"batch_size: expected an int >= 1, got {batch_size!r}")
    check_writable_folder(out.parent if str(out.parent) else Path("."))
    ckpt = read_checkpoint(checkpoint)
    config = checkpoint_config(ckpt, checkpoint)
    model = IAG(config)
    load_weights(model, ckpt["model"], checkpoint)
    model.to(torch_device).eval()
    return data, out, checkpoint, ckpt, config, model, torch_device


def run_info(checkpoint: Path, ckpt: Mapping[str, Any], config: Any, data: Path, setting: str, dataset: PiadDataset,
             started: float, **eval_fields: Any) -> dict[str, Any]:
    """The record of an evaluation run written into its results JSON: the weights (path, content
    hash, epoch, architecture), the test split evaluated and ``eval_fields`` (the run's settings)."""
    return {
        "checkpoint": str(checkpoint.resolve()),
        "checkpoint_sha256": file_sha256(checkpoint),  # names the weights, so results can be matched to a model
        "checkpoint_epoch": ckpt.get("Epoch"),
        "model_config": config.to_dict(),
        "published_architecture": config.is_published,
        "eval": {
            "data": str(data.resolve()),
            "setting": setting,
            "split": "test",
            **eval_fields,
            "skipped": dataset.skipped,
            "skipped_problems": dataset.problems,
        },
        "seconds": round(time.perf_counter() - started, 3),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def run_evaluation(
    data: str | Path,
    setting: str,
    checkpoint: str | Path,
    out: str | Path,
    *,
    save_predictions: bool = False,
    corruption: str | None = None,
    batch_size: int = 8,
    device: str = "auto",
    skip_bad: bool = False,
    seed: int = 0,
    num_workers: int = 0,
    progress: bool = True,
) -> EvalRun:
    """``iag-eval``: evaluate a checkpoint on the PIAD test pairs of ``setting``; write the results.

    Inputs are checked before any work: the data folder exists, the
    checkpoint reads, ``out`` is a ``.json`` in a writable folder, the
    corruption and device are valid.

    Raises:
        DatasetError, CheckpointError, InputError, OutputError: bad input,
            with the file and what was expected.
    """
    parsed = parse_corruption(corruption) if corruption is not None else None
    data, out, checkpoint, ckpt, config, model, torch_device = load_evaluation_inputs(
        data, setting, checkpoint, out, batch_size=batch_size, device=device)
    started = time.perf_counter()
    dataset = PiadDataset(data, setting, "test", skip_bad=skip_bad, body=model.config.body_cue)
    result = evaluate(
        model, dataset, batch_size=batch_size, device=torch_device, corruption=parsed, seed=seed,
        progress=progress, num_workers=num_workers, keep_predictions=save_predictions,
    )
    info = run_info(
        checkpoint, ckpt, config, data, setting, dataset, started,
        corruption=None if parsed is None else {"kind": parsed[0], "level": parsed[1]},
        seed=seed, batch_size=batch_size, device=str(torch_device), skip_bad=skip_bad,
    )
    files = write_results(result, out, info, save_predictions=save_predictions)
    return EvalRun(result=result, files=files, info=info, skipped=dataset.skipped)
