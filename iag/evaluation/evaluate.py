"""Evaluation on PIAD test pairs: a model run over a dataset's pairs, scored pair by pair.

:func:`evaluate` runs a model over a dataset's pairs and returns an
:class:`~iag.evaluation.eval_result.EvalResult`: the four PIAD metrics of every pair (with its image,
cloud, object and affordance), the dataset figures, and the tables per
affordance and per object (as the paper's Tab. 1 / C.2).

With a corruption (PointCloud-C's seven at levels 0..4 or our own four, see
:mod:`iag.data.corrupt`) each test cloud is corrupted, seeded per pair, and the
ground truth follows the points that were kept; points a corruption adds
have ground truth 0 and are scored. :mod:`iag.evaluation.corruption_suite` runs a whole
suite (PIAD-C) in one pass over the images.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Subset
from tqdm import tqdm

from iag.affordances import top1_in_object
from iag.constants import AFFORDANCES, OBJECTS
from iag.data.corrupt import parse_corruption
from iag.data.collate import collate
from iag.errors import DatasetError, InputError
from iag.evaluation.eval_result import EvalResult
from iag.evaluation.metrics import METRIC_NAMES, per_sample_metrics
from iag.network.model import IAG

__all__ = ["evaluate", "pick_device"]


def pick_device(name: str | torch.device = "auto") -> torch.device:
    """``"auto"``: CUDA when available, else CPU; otherwise the named device, checked."""
    if isinstance(name, torch.device):
        device = name
    else:
        text = str(name).strip().lower()
        if text == "auto":
            return torch.device("cuda" if torch.cuda.is_available() else "cpu")
        try:
            device = torch.device(text)
        except (RuntimeError, ValueError):
            raise InputError(f"device: {name!r} is not a device; expected auto, cpu, cuda or cuda:K") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise InputError(f"device: {name!r} requested but no CUDA device is available here (use cpu)")
    if device.type not in ("cpu", "cuda"):
        raise InputError(f"device: {name!r} is not supported; expected auto, cpu, cuda or cuda:K")
    return device


def with_corruption(dataset, corruption: str | tuple[str, float], seed: int):
    """A shallow copy of a :class:`PiadDataset` whose clouds are corrupted (seeded per pair)."""
    if not hasattr(dataset, "corruption"):
        raise InputError(f"corruption: needs a PiadDataset (got {type(dataset).__name__}); pass corruption= to the dataset instead")
    if dataset.corruption is not None:
        raise InputError(f"corruption: the dataset is already corrupted with {dataset.corruption}; pass only one")
    if isinstance(corruption, str):
        parsed = parse_corruption(corruption)
    else:
        kind, level = corruption
        parsed = parse_corruption(f"{kind}:{level}")
    view = copy.copy(dataset)  # shares the parsed clouds; only the corruption differs
    view.corruption = parsed
    view.corruption_seed = int(seed)
    return view


def evaluate(
    model: IAG,
    dataset,
    *,
    batch_size: int = 8,
    device: str | torch.device = "cpu",
    corruption: str | tuple[str, float] | None = None,
    seed: int = 0,
    progress: bool = True,
    num_workers: int = 0,
    keep_predictions: bool = False,
    indices: Sequence[int] | None = None,
) -> EvalResult:
    """Ground every pair of ``dataset`` and measure it against the ground truth.

    Args:
        model: an :class:`IAG` (put in eval mode for the run, then restored).
        dataset: items as :class:`~iag.data.piad_dataset.PiadDataset` gives them
            (``points [P, 3, N]``, ``labels [P, N]``, ...); each of an item's
            P clouds is one pair.
        batch_size: items per forward pass.
        device: where the model runs (it is moved there).
        corruption: ``"KIND[:LEVEL]"`` or ``(kind, level)``, applied to each
            cloud with a per-pair seed derived from ``seed``; needs a
            :class:`~iag.data.piad_dataset.PiadDataset`.
        seed: seed of the corruption.
        progress: show a tqdm bar.
        num_workers: DataLoader worker processes.
        keep_predictions: keep the heatmaps, labels and point indices.
        indices: evaluate only these dataset items (e.g. one process's share).

    Returns:
        :class:`EvalResult` with the samples in the order of ``indices`` (or
        the dataset).
    """
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise InputError(f"batch_size: expected an int >= 1, got {batch_size!r}")
    device = pick_device(device)
    if corruption is not None:
        dataset = with_corruption(dataset, corruption, seed)
    positions = list(range(len(dataset))) if indices is None else [int(i) for i in indices]
    subset = Subset(dataset, positions)
    loader = DataLoader(
        subset, batch_size=batch_size, shuffle=False, num_workers=num_workers, collate_fn=collate,
        pin_memory=device.type == "cuda",
        generator=torch.Generator().manual_seed(0),  # leaves the global RNG untouched
    )
    was_training = model.training
    model.to(device).eval()
    samples: list[dict[str, Any]] = []
    kept: dict[str, list[np.ndarray]] = {"heatmaps": [], "labels": [], "point_index": []}
    try:
        with torch.inference_mode():
            for batch in tqdm(loader, desc="evaluate", unit="batch", disable=not progress, leave=False):
                b, p = batch["points"].shape[:2]
                img = batch["img"].to(device).repeat_interleave(p, dim=0)
                points = batch["points"].to(device).reshape(b * p, *batch["points"].shape[2:])
                sub_box = batch["sub_box"].to(device).repeat_interleave(p, dim=0)
                obj_box = batch["obj_box"].to(device).repeat_interleave(p, dim=0)
                aspect = batch["image_aspect"].to(device).repeat_interleave(p, dim=0)
                body = batch["body"].to(device).repeat_interleave(p, dim=0) if "body" in batch else None
                out = model(img, points, sub_box, obj_box, aspect, body)
                heatmaps = out.heatmap.float().cpu().numpy()
                labels = batch["labels"].reshape(b * p, -1).numpy()
                logits = out.logits.float().cpu().numpy()
                predicted = logits.argmax(axis=1).tolist()
                objects = [batch["object_class"][row // p] for row in range(b * p)]
                # Given the object's class, a gated model answers with its head's own logits among the class's.
                own = model.class_given_logits(out).float().cpu().numpy()
                in_object = top1_in_object(own, objects) if logits.shape[1] == len(AFFORDANCES) else [""] * (b * p)
                named = [""] * (b * p) if out.object_logits is None else [OBJECTS[k] for k in out.gate_object_logits.argmax(1).tolist()]
                metrics = per_sample_metrics(heatmaps, labels)
                for row in range(b * p):
                    i, j = divmod(row, p)
                    sample = {
                        "index": int(batch["index"][i]),
                        "pair": j,
                        "object": batch["object_class"][i],
                        "affordance": batch["affordance_name"][i],
                        "predicted_affordance": AFFORDANCES[predicted[row]] if predicted[row] < len(AFFORDANCES) else str(predicted[row]),
                        "predicted_in_object": in_object[row],
                        "predicted_object": named[row],
                        "image": batch["image_path"][i],
                        "box": batch["box_path"][i],
                        "cloud": batch["cloud_paths"][i][j],
                    }
                    sample.update({name: float(metrics[name][row]) for name in METRIC_NAMES})
                    samples.append(sample)
                if keep_predictions:
                    kept["heatmaps"].append(heatmaps.astype(np.float32))
                    kept["labels"].append(labels.astype(np.float32))
                    kept["point_index"].append(batch["point_index"].reshape(b * p, -1).numpy())
    finally:
        model.train(was_training)
    if not samples:
        raise DatasetError(getattr(dataset, "root", "<dataset>"), "no pairs to evaluate")
    arrays = {key: np.concatenate(values) for key, values in kept.items()} if keep_predictions else {}
    return EvalResult.from_samples(samples, **arrays)
