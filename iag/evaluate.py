"""Evaluation on PIAD test pairs: per-sample metrics and the paper's tables.

:func:`evaluate` runs a model over a dataset's pairs and returns an
:class:`EvalResult`: the four PIAD metrics of every pair (with its image,
cloud, object and affordance), the dataset figures, and the tables per
affordance and per object (as the paper's Tab. 1 / C.2). :func:`run_evaluation`
is the whole ``iag-eval`` command: it checks its inputs before any work, loads
a checkpoint (the published ones or ours), evaluates the test pairs and writes
``RESULTS.json`` with CSVs beside it, every file atomically.

With a corruption (PointCloud-C's seven at levels 0..4 or our own four, see
:mod:`iag.corrupt`) each test cloud is corrupted, seeded per pair, and the
ground truth follows the points that were kept; points a corruption adds
have ground truth 0 and are scored. :mod:`iag.corruption_suite` runs a whole
suite (PIAD-C) in one pass over the images.
"""

from __future__ import annotations

import copy
import csv
import io
import json
import logging
import math
import os
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Subset
from tqdm import tqdm

from iag.affordances import top1_in_object
from iag.atomic import atomic_path, atomic_write_text
from iag.checkpoint import checkpoint_config, load_weights, read_checkpoint
from iag.constants import AFFORDANCES, OBJECTS, SETTINGS
from iag.corrupt import parse_corruption
from iag.data import PiadDataset, collate
from iag.errors import DatasetError, InputError, OutputError
from iag.metrics import METRIC_NAMES, format_table, grouped_metrics, per_sample_metrics, summarize
from iag.model import IAG
from iag.results import file_sha256

__all__ = [
    "EvalResult",
    "evaluate",
    "run_evaluation",
    "output_paths",
    "check_writable_folder",
    "load_evaluation_inputs",
    "pick_device",
]

log = logging.getLogger(__name__)

# Per-sample fields besides the metrics, in CSV column order.
SAMPLE_FIELDS = ("index", "pair", "object", "affordance", "predicted_affordance", "predicted_in_object", "predicted_object",
                 "image", "box", "cloud")
GROUP_FIELDS = ("pairs", "defined_pairs", *METRIC_NAMES)


# --------------------------------------------------------------------- results


@dataclass
class EvalResult:
    """Metrics of ``K`` evaluated pairs.

    Attributes:
        samples: one dict per pair, in dataset order: ``index`` (dataset
            item), ``pair`` (cloud of that item), ``object``, ``affordance``,
            ``predicted_affordance`` (arg-max of the logits),
            ``predicted_in_object`` (arg-max among the object's affordances,
            :func:`iag.affordances.top1_in_object`), ``predicted_object`` (the
            class a model's object gate reads in the cloud; "" without one), ``image``,
            ``box``, ``cloud`` paths and the metrics ``AUC``, ``aIOU`` (percent,
            NaN without a positive point), ``SIM``, ``MAE``.
        overall: dataset figures (see :func:`iag.metrics.summarize`).
        per_affordance: ``{affordance: figures}`` in PIAD's affordance order.
        per_object: ``{object: figures}`` in PIAD's object order.
        heatmaps: ``[K, N]`` float32 predictions when kept, else None.
        labels: ``[K, N]`` float32 ground truth the metrics used, when kept.
        point_index: ``[K, N]`` int64, the point of the cloud file (after
            resampling to 2048) each heatmap value belongs to, when kept.
    """

    samples: list[dict[str, Any]]
    overall: dict[str, float]
    per_affordance: dict[str, dict[str, float]]
    per_object: dict[str, dict[str, float]]
    heatmaps: np.ndarray | None = None
    labels: np.ndarray | None = None
    point_index: np.ndarray | None = None

    @classmethod
    def from_samples(
        cls,
        samples: Sequence[Mapping[str, Any]],
        *,
        heatmaps: np.ndarray | None = None,
        labels: np.ndarray | None = None,
        point_index: np.ndarray | None = None,
    ) -> EvalResult:
        """Summarise per-sample records (e.g. gathered from several processes)."""
        samples = [dict(s) for s in samples]
        per_sample = {name: np.array([s[name] for s in samples], dtype=np.float64) for name in METRIC_NAMES}
        return cls(
            samples=samples,
            overall=summarize(per_sample),
            per_affordance=grouped_metrics(per_sample, [s["affordance"] for s in samples], AFFORDANCES),
            per_object=grouped_metrics(per_sample, [s["object"] for s in samples], OBJECTS),
            heatmaps=heatmaps,
            labels=labels,
            point_index=point_index,
        )

    def tables(self, name: str = "Overall") -> str:
        """The overall, per-affordance and per-object tables as text (metric rows, group columns)."""
        return "\n\n".join(
            [
                format_table({name: self.overall}, title=f"{name}: {self.overall['pairs']} pairs"),
                format_table(self.per_affordance, title="Per affordance"),
                format_table(self.per_object, title="Per object"),
            ]
        )

    @property
    def top1(self) -> dict[str, float]:
        """The share of pairs whose top-1 affordance is right: ``network`` (the arg-max of all 17 logits) and
        ``in_object`` (the arg-max among the object's affordances, :func:`iag.affordances.top1_in_object`);
        with an object gate, also ``object``: the share whose cloud the object head names right."""
        n = len(self.samples)
        network = sum(s["predicted_affordance"] == s["affordance"] for s in self.samples)
        in_object = sum(s.get("predicted_in_object") == s["affordance"] for s in self.samples)
        shares = {"network": network / n if n else math.nan, "in_object": in_object / n if n else math.nan}
        if n and any(s.get("predicted_object") for s in self.samples):
            shares["object"] = sum(s.get("predicted_object") == s["object"] for s in self.samples) / n
        return shares

    def top1_line(self) -> str:
        """``top-1 affordance: 99.06% of 106 pairs; among the object's affordances: 99.06%`` (and, with an
        object gate, ``; the object head names the cloud's class in 100.00%``)."""
        top1 = self.top1
        line = (f"top-1 affordance: {100 * top1['network']:.2f}% of {len(self.samples)} pairs; "
                f"among the object's affordances: {100 * top1['in_object']:.2f}%")
        if "object" in top1:
            line += f"; the object head names the cloud's class in {100 * top1['object']:.2f}%"
        return line

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (NaN becomes None): overall, top1, per_affordance, per_object, samples."""
        return _json_ready(
            {
                "overall": self.overall,
                "top1": self.top1,
                "per_affordance": self.per_affordance,
                "per_object": self.per_object,
                "samples": self.samples,
            }
        )


def _json_ready(value: Any) -> Any:
    """Plain JSON values: NaN / inf become None, numpy scalars Python numbers, tuples lists."""
    if isinstance(value, Mapping):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, (np.floating, float)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, Path):
        return str(value)
    return value


# --------------------------------------------------------------------- evaluation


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


def _with_corruption(dataset, corruption: str | tuple[str, float], seed: int):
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
        dataset: items as :class:`~iag.data.PiadDataset` gives them
            (``points [P, 3, N]``, ``labels [P, N]``, ...); each of an item's
            P clouds is one pair.
        batch_size: items per forward pass.
        device: where the model runs (it is moved there).
        corruption: ``"KIND[:LEVEL]"`` or ``(kind, level)``, applied to each
            cloud with a per-pair seed derived from ``seed``; needs a
            :class:`~iag.data.PiadDataset`.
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
        dataset = _with_corruption(dataset, corruption, seed)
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
                out = model(img, points, sub_box, obj_box, aspect)
                heatmaps = out.heatmap.float().cpu().numpy()
                labels = batch["labels"].reshape(b * p, -1).numpy()
                logits = out.logits.float().cpu().numpy()
                predicted = logits.argmax(axis=1).tolist()
                objects = [batch["object_class"][row // p] for row in range(b * p)]
                # Given the object's class, a gated model answers with its head's own logits among the class's.
                own = logits if out.head_logits is None else out.head_logits.float().cpu().numpy()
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


# --------------------------------------------------------------------- the command


def check_writable_folder(folder: str | Path) -> Path:
    """Create ``folder`` if needed and prove a file can be written in it.

    Raises:
        OutputError: the folder cannot be made, or a file in it cannot be written.
    """
    folder = Path(folder).expanduser()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-test.", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputError(f"{folder}: cannot write output here ({exc.strerror or exc})") from None
    return folder


def output_paths(out: str | Path) -> dict[str, Path]:
    """Where ``iag-eval --out RESULTS.json`` writes: the JSON, four CSVs and the predictions."""
    out = Path(out)
    stem = out.with_suffix("")
    return {
        "json": out,
        "overall": Path(f"{stem}_overall.csv"),
        "per_affordance": Path(f"{stem}_per_affordance.csv"),
        "per_object": Path(f"{stem}_per_object.csv"),
        "per_sample": Path(f"{stem}_per_sample.csv"),
        "predictions": Path(f"{stem}_predictions.npz"),
    }


def _csv_text(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        writer.writerow(["" if isinstance(v, float) and math.isnan(v) else v for v in row])
    return buffer.getvalue()


def _group_rows(groups: Mapping[str, Mapping[str, float]]) -> list[list[Any]]:
    return [[name, *(figures[f] for f in GROUP_FIELDS)] for name, figures in groups.items()]


def write_results(result: EvalResult, out: str | Path, info: Mapping[str, Any], *, save_predictions: bool = False) -> dict[str, Path]:
    """Write ``out`` (JSON: ``info`` plus the result) and the CSVs beside it, atomically.

    Returns:
        The paths written, by kind (see :func:`output_paths`).
    """
    paths = output_paths(out)
    written = {}
    atomic_write_text(paths["overall"], _csv_text(("group", *GROUP_FIELDS), _group_rows({"overall": result.overall})))
    atomic_write_text(paths["per_affordance"], _csv_text(("affordance", *GROUP_FIELDS), _group_rows(result.per_affordance)))
    atomic_write_text(paths["per_object"], _csv_text(("object", *GROUP_FIELDS), _group_rows(result.per_object)))
    atomic_write_text(
        paths["per_sample"],
        _csv_text((*SAMPLE_FIELDS, *METRIC_NAMES), [[s[k] for k in (*SAMPLE_FIELDS, *METRIC_NAMES)] for s in result.samples]),
    )
    written.update({k: paths[k] for k in ("overall", "per_affordance", "per_object", "per_sample")})
    if save_predictions:
        if result.heatmaps is None:
            raise InputError("save_predictions: the result holds no heatmaps (evaluate with keep_predictions=True)")
        with atomic_path(paths["predictions"]) as tmp, open(tmp, "wb") as handle:
            np.savez_compressed(
                handle,
                heatmaps=result.heatmaps,
                labels=result.labels,
                point_index=result.point_index,
                image_paths=np.array([s["image"] for s in result.samples]),
                box_paths=np.array([s["box"] for s in result.samples]),
                cloud_paths=np.array([s["cloud"] for s in result.samples]),
                objects=np.array([s["object"] for s in result.samples]),
                affordances=np.array([s["affordance"] for s in result.samples]),
            )
        written["predictions"] = paths["predictions"]
    return write_result_json(paths["json"], info, result.to_dict(), written)


def write_result_json(path: Path, info: Mapping[str, Any], result: Mapping[str, Any], written: dict[str, Path]) -> dict[str, Path]:
    """Write the results JSON (the run's ``info``, the ``result`` and the other files written) atomically.

    Returns ``written`` with ``"json"`` added.
    """
    document = {**_json_ready(dict(info)), **result, "files": {k: str(v) for k, v in written.items()}}
    atomic_write_text(path, json.dumps(document, indent=1, allow_nan=False) + "\n")
    written["json"] = path
    return written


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
    dataset = PiadDataset(data, setting, "test", skip_bad=skip_bad)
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
