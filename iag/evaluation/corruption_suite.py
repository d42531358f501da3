"""A robustness suite in one command: PIAD-C, PIAD's test pairs under PointCloud-C's 35 corruptions.

:func:`evaluate_suite` grounds every test pair clean and under each of the
suite's corruptions at each level (``pointcloud-c``: the seven of
:mod:`iag.data.corrupt_pointcloud_c` at levels 0..4). Each batch of images is read
and encoded once (:meth:`iag.network.model.IAG.encode_image`) and grounded on the
clean clouds and on all 35 corrupted ones; the corrupted clouds are those of
``iag-eval --corrupt KIND:LEVEL`` with the same seed (same per-pair draws),
so a suite entry equals that single run.

The result, :class:`SuiteResult`, is plain data: the clean figures, the
figures per corruption and level, the mean over the levels of each
corruption and the mean over the corruptions (GEAL's PIAD-C protocol:
averages of the per-level dataset figures). :func:`drop_against_clean` gives
how much each row lost against clean. :func:`write_suite` writes it as JSON
and as two CSVs: ``*_robustness.csv`` (one row per corruption and level, its
mean, the clean and the overall mean rows) and ``*_table.csv`` (a paper's
robustness table: metric rows, one column per corruption's mean, clean first
and the mean last). :func:`run_suite_evaluation` is ``iag-eval
--corrupt-suite``.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from iag.atomic import atomic_write_text
from iag.constants import AFFORDANCES
from iag.data.corrupt_pointcloud_c import LEVELS, POINTCLOUD_C
from iag.data.piad_dataset import PiadDataset
from iag.data.collate import collate
from iag.errors import DatasetError, InputError
from iag.evaluation.eval_result import EvalResult, json_ready
from iag.evaluation.eval_files import csv_text, write_result_json
from iag.evaluation.evaluate import with_corruption, pick_device
from iag.evaluation.eval_command import load_evaluation_inputs, run_info
from iag.evaluation.metrics import METRIC_NAMES, format_table, per_sample_metrics
from iag.network.model import IAG

__all__ = [
    "SUITES",
    "SuiteResult",
    "evaluate_suite",
    "drop_against_clean",
    "suite_paths",
    "write_suite",
    "SuiteRun",
    "run_suite_evaluation",
]

log = logging.getLogger(__name__)

SUITES: dict[str, tuple[tuple[str, ...], tuple[int, ...]]] = {"pointcloud-c": (POINTCLOUD_C, LEVELS)}
HIGHER_IS_BETTER = {"AUC": True, "aIOU": True, "SIM": True, "MAE": False}
FIGURE_FIELDS = ("pairs", "defined_pairs", *METRIC_NAMES)


def _mean(rows: Sequence[Mapping[str, float]]) -> dict[str, float]:
    """Mean of each metric over ``rows`` (rows where it is NaN left out; NaN when none has it)."""
    out = {}
    for name in METRIC_NAMES:
        values = [float(r[name]) for r in rows if r.get(name) is not None and math.isfinite(float(r[name]))]
        out[name] = float(np.mean(values)) if values else math.nan
    return out


def _figures(value: Mapping[str, Any]) -> dict[str, float]:
    """Dataset figures from JSON (None back to NaN)."""
    out = {}
    for key in FIGURE_FIELDS:
        if key in value:
            v = value[key]
            out[key] = int(v) if key in ("pairs", "defined_pairs") else (math.nan if v is None else float(v))
    return out


@dataclass
class SuiteResult:
    """The figures of one robustness suite.

    Attributes:
        suite: its name (``"pointcloud-c"``).
        clean: dataset figures of the clean pairs (``AUC``, ``aIOU`` in
            percent, ``SIM``, ``MAE``, ``pairs``, ``defined_pairs``).
        levels: ``{kind: {level: figures}}``, kinds and levels in the suite's
            order.
        seed: seed of the corruptions.
    """

    suite: str
    clean: dict[str, float]
    levels: dict[str, dict[int, dict[str, float]]]
    seed: int = 0

    @property
    def kinds(self) -> tuple[str, ...]:
        return tuple(self.levels)

    def mean_over_levels(self) -> dict[str, dict[str, float]]:
        """``{kind: metrics}``: each corruption's figures averaged over its levels."""
        return {kind: _mean(list(by_level.values())) for kind, by_level in self.levels.items()}

    def mean_over_corruptions(self) -> dict[str, float]:
        """The metrics averaged over the corruptions' means (the last column of a robustness table)."""
        return _mean(list(self.mean_over_levels().values()))

    def rows(self) -> list[dict[str, Any]]:
        """The long table: ``clean``, then per kind its levels and ``mean``, then the overall ``mean``.

        Each row: ``corruption``, ``level`` (an int, ``"mean"`` or ``""``
        for clean), the four metrics, and ``pairs`` / ``defined_pairs`` where
        they apply.
        """
        rows = [{"corruption": "clean", "level": "", **self.clean}]
        means = self.mean_over_levels()
        for kind, by_level in self.levels.items():
            rows.extend({"corruption": kind, "level": level, **figures} for level, figures in by_level.items())
            rows.append({"corruption": kind, "level": "mean", **means[kind]})
        rows.append({"corruption": "mean", "level": "mean", **self.mean_over_corruptions()})
        return rows

    def table_columns(self) -> dict[str, dict[str, float]]:
        """``{column: metrics}`` of a paper's robustness table: clean, each corruption's mean, the mean."""
        return {"clean": self.clean, **self.mean_over_levels(), "mean": self.mean_over_corruptions()}

    def tables(self) -> str:
        """The robustness table, then each corruption by level, as text (metric rows)."""
        means = self.mean_over_levels()
        parts = [format_table(self.table_columns(), title=f"{self.suite}: {self.clean.get('pairs', '?')} pairs; "
                                                            "each corruption averaged over its levels")]
        for kind, by_level in self.levels.items():
            columns = {f"level {level}": figures for level, figures in by_level.items()}
            parts.append(format_table({**columns, "mean": means[kind]}, title=kind))
        return "\n\n".join(parts)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: ``suite``, ``seed``, ``clean``, ``levels`` (``{kind: {"0": figures}}``),
        ``mean_over_levels``, ``mean_over_corruptions``, ``drop_against_clean``, ``rows``."""
        return json_ready({
            "suite": self.suite,
            "seed": self.seed,
            "clean": self.clean,
            "levels": {kind: {str(level): f for level, f in by_level.items()} for kind, by_level in self.levels.items()},
            "mean_over_levels": self.mean_over_levels(),
            "mean_over_corruptions": self.mean_over_corruptions(),
            "drop_against_clean": drop_against_clean(self),
            "rows": self.rows(),
        })

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "suite") -> SuiteResult:
        """Read :meth:`to_dict`'s output back (e.g. a suite's JSON, for a results view).

        Raises:
            InputError: a field is missing or malformed (``source`` names the document).
        """
        try:
            levels = {
                str(kind): {int(level): _figures(f) for level, f in by_level.items()}
                for kind, by_level in data["levels"].items()
            }
            return cls(str(data["suite"]), _figures(data["clean"]), levels, int(data.get("seed", 0)))
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise InputError(f"{source}: not a robustness suite result ({type(exc).__name__}: {exc}); "
                             "expected suite, clean and levels as iag-eval --corrupt-suite writes them") from None


def drop_against_clean(result: SuiteResult | Mapping[str, Any]) -> dict[str, dict[str, float]]:
    """How much each suite row lost against the clean figures; positive = worse, for all four metrics.

    ``clean - corrupted`` for AUC, aIOU (percentage points) and SIM, and
    ``corrupted - clean`` for MAE (lower is better).

    Args:
        result: a :class:`SuiteResult` or its :meth:`~SuiteResult.to_dict`.

    Returns:
        ``{"KIND:LEVEL": drops, "KIND": drops of the mean over levels,
        "mean": drops of the mean over corruptions}``, each ``{metric: value}``.
    """
    if not isinstance(result, SuiteResult):
        result = SuiteResult.from_dict(result)
    clean = result.clean

    def drop(figures: Mapping[str, float]) -> dict[str, float]:
        out = {}
        for name in METRIC_NAMES:
            value = float(figures[name]) - float(clean[name])
            out[name] = -value if HIGHER_IS_BETTER[name] else value
        return out

    drops: dict[str, dict[str, float]] = {}
    means = result.mean_over_levels()
    for kind, by_level in result.levels.items():
        for level, figures in by_level.items():
            drops[f"{kind}:{level}"] = drop(figures)
        drops[kind] = drop(means[kind])
    drops["mean"] = drop(result.mean_over_corruptions())
    return drops


def _conditions(suite: str) -> list[tuple[str, int]]:
    if suite not in SUITES:
        raise InputError(f"corrupt-suite: unknown suite {suite!r}; expected one of {', '.join(SUITES)}")
    kinds, levels = SUITES[suite]
    return [(kind, level) for kind in kinds for level in levels]


def evaluate_suite(
    model: IAG,
    dataset: PiadDataset,
    suite: str = "pointcloud-c",
    *,
    seed: int = 0,
    batch_size: int = 8,
    device: str | torch.device = "cpu",
    progress: bool = True,
    num_workers: int = 0,
) -> SuiteResult:
    """Ground every pair of ``dataset`` clean and under each corruption of ``suite``.

    Args:
        model: an :class:`IAG` (eval mode for the run, then restored).
        dataset: an uncorrupted :class:`~iag.data.piad_dataset.PiadDataset` (its test
            split for PIAD-C).
        suite: a name of :data:`SUITES`.
        seed: seed of the corruptions (as ``iag-eval --seed``).
        batch_size: items per forward pass.
        device: where the model runs.
        progress: a tqdm bar over (batch, condition) steps.
        num_workers: DataLoader worker processes (images and clean clouds).

    Returns:
        :class:`SuiteResult`.
    """
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise InputError(f"batch_size: expected an int >= 1, got {batch_size!r}")
    conditions = _conditions(suite)
    device = pick_device(device)
    views = {condition: with_corruption(dataset, condition, seed) for condition in conditions}
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=num_workers, collate_fn=collate,
                        generator=torch.Generator().manual_seed(0))
    samples: dict[Any, list[dict[str, Any]]] = {None: [], **{c: [] for c in conditions}}
    was_training = model.training
    model.to(device).eval()
    try:
        with torch.inference_mode(), tqdm(total=len(loader) * (1 + len(conditions)), desc=f"{suite} suite",
                                           unit="step", disable=not progress, leave=False) as bar:
            for batch in loader:
                b, p = batch["points"].shape[:2]
                image = model.encode_image(batch["img"].to(device).repeat_interleave(p, dim=0),
                                           batch["sub_box"].to(device).repeat_interleave(p, dim=0),
                                           batch["obj_box"].to(device).repeat_interleave(p, dim=0),
                                           batch["image_aspect"].to(device).repeat_interleave(p, dim=0),
                                           batch["body"].to(device).repeat_interleave(p, dim=0) if "body" in batch else None)
                for condition in (None, *conditions):
                    if condition is None:
                        points, labels = batch["points"], batch["labels"]
                    else:
                        clouds = [views[condition].item_clouds(int(i)) for i in batch["index"]]
                        points = torch.stack([c["points"] for c in clouds])
                        labels = torch.stack([c["labels"] for c in clouds])
                    out = model(image, points.to(device).reshape(b * p, *points.shape[2:]), None, None)
                    metrics = per_sample_metrics(out.heatmap.float().cpu().numpy(), labels.reshape(b * p, -1).numpy())
                    predicted = out.logits.argmax(dim=1).cpu().tolist()
                    for row in range(b * p):
                        i, j = divmod(row, p)
                        sample = {
                            "index": int(batch["index"][i]), "pair": j, "object": batch["object_class"][i],
                            "affordance": batch["affordance_name"][i],
                            "predicted_affordance": AFFORDANCES[predicted[row]] if predicted[row] < len(AFFORDANCES) else str(predicted[row]),
                        }
                        sample.update({name: float(metrics[name][row]) for name in METRIC_NAMES})
                        samples[condition].append(sample)
                    bar.update(1)
    finally:
        model.train(was_training)
    if not samples[None]:
        raise DatasetError(getattr(dataset, "root", "<dataset>"), "no pairs to evaluate")
    overall = {condition: EvalResult.from_samples(rows).overall for condition, rows in samples.items()}
    levels: dict[str, dict[int, dict[str, float]]] = {}
    for kind, level in conditions:
        levels.setdefault(kind, {})[level] = overall[(kind, level)]
    return SuiteResult(suite, overall[None], levels, int(seed))


def suite_paths(out: str | Path) -> dict[str, Path]:
    """Where ``iag-eval --corrupt-suite ... --out RESULTS.json`` writes: the JSON and two CSVs."""
    out = Path(out)
    stem = out.with_suffix("")
    return {"json": out, "robustness": Path(f"{stem}_robustness.csv"), "table": Path(f"{stem}_table.csv")}


def write_suite(result: SuiteResult, out: str | Path, info: Mapping[str, Any]) -> dict[str, Path]:
    """Write ``out`` (JSON: ``info`` and :meth:`SuiteResult.to_dict`) and the CSVs beside it, atomically."""
    paths = suite_paths(out)
    header = ("corruption", "level", *METRIC_NAMES, "pairs", "defined_pairs")
    rows = [[row.get(k, "") for k in header] for row in result.rows()]
    atomic_write_text(paths["robustness"], csv_text(header, rows))
    columns = result.table_columns()
    atomic_write_text(paths["table"], csv_text(("metric", *columns), [[m, *(columns[c][m] for c in columns)] for m in METRIC_NAMES]))
    written = {"robustness": paths["robustness"], "table": paths["table"]}
    return write_result_json(paths["json"], info, result.to_dict(), written)


@dataclass
class SuiteRun:
    """What :func:`run_suite_evaluation` did: the result, the files written and the settings."""

    result: SuiteResult
    files: dict[str, Path]
    info: dict[str, Any] = field(default_factory=dict)
    skipped: int = 0


def run_suite_evaluation(
    data: str | Path,
    setting: str,
    checkpoint: str | Path,
    out: str | Path,
    suite: str = "pointcloud-c",
    *,
    batch_size: int = 8,
    device: str = "auto",
    skip_bad: bool = False,
    seed: int = 0,
    num_workers: int = 0,
    progress: bool = True,
) -> SuiteRun:
    """``iag-eval --corrupt-suite SUITE``: the suite on the test pairs of ``setting``; write the results.

    Raises:
        DatasetError, CheckpointError, InputError, OutputError: bad input,
            with the file and what was expected (checked before any work).
    """
    conditions = _conditions(suite)
    data, out, checkpoint, ckpt, config, model, torch_device = load_evaluation_inputs(
        data, setting, checkpoint, out, batch_size=batch_size, device=device)
    started = time.perf_counter()
    dataset = PiadDataset(data, setting, "test", skip_bad=skip_bad, body=model.config.body_cue)
    result = evaluate_suite(model, dataset, suite, seed=seed, batch_size=batch_size, device=torch_device,
                            progress=progress, num_workers=num_workers)
    info = run_info(
        checkpoint, ckpt, config, data, setting, dataset, started,
        corruption_suite=suite, conditions=len(conditions), added_points_ground_truth=0,
        seed=seed, batch_size=batch_size, device=str(torch_device), skip_bad=skip_bad,
    )
    files = write_suite(result, out, info)
    return SuiteRun(result=result, files=files, info=info, skipped=dataset.skipped)
