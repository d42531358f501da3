"""Writing an evaluation: ``RESULTS.json`` with CSVs beside it, every file atomically."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from iag.atomic import atomic_path, atomic_write_text
from iag.errors import InputError, OutputError
from iag.evaluation.eval_result import EvalResult, GROUP_FIELDS, SAMPLE_FIELDS, json_ready
from iag.evaluation.metrics import METRIC_NAMES

__all__ = ["output_paths", "check_writable_folder"]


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


def csv_text(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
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
    atomic_write_text(paths["overall"], csv_text(("group", *GROUP_FIELDS), _group_rows({"overall": result.overall})))
    atomic_write_text(paths["per_affordance"], csv_text(("affordance", *GROUP_FIELDS), _group_rows(result.per_affordance)))
    atomic_write_text(paths["per_object"], csv_text(("object", *GROUP_FIELDS), _group_rows(result.per_object)))
    atomic_write_text(
        paths["per_sample"],
        csv_text((*SAMPLE_FIELDS, *METRIC_NAMES), [[s[k] for k in (*SAMPLE_FIELDS, *METRIC_NAMES)] for s in result.samples]),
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
    document = {**json_ready(dict(info)), **result, "files": {k: str(v) for k, v in written.items()}}
    atomic_write_text(path, json.dumps(document, indent=1, allow_nan=False) + "\n")
    written["json"] = path
    return written
