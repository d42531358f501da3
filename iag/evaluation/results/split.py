"""A split's per-pair figures: overall, per-affordance and per-object tables, confusion, ranking."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from iag.constants import AFFORDANCES, OBJECTS
from iag.errors import InputError
from iag.evaluation.metrics import METRIC_NAMES, format_metric, grouped_metrics, summarize
from iag.evaluation.results.keys import ALL, CACHE_FORMAT, ResultsKey, lower_is_better


@dataclass(frozen=True)
class Confusion:
    """The predicted top-1 affordance against the true one."""

    labels: tuple[str, ...]  # row and column names, PIAD's affordance order
    counts: np.ndarray  # [L, L] int64, rows: true, columns: predicted
    accuracy: float  # share of pairs on the diagonal

    @property
    def pairs(self) -> int:
        return int(self.counts.sum())


@dataclass
class SplitResults:
    """The per-pair figures of one model on one split (dataset order).

    Attributes:
        key: what they were computed from (None when unknown).
        model: a display name of the model.
        images / clouds: ``K`` paths, as ``iag-eval`` records them.
        objects / affordances: ``K`` object classes and true affordances.
        predicted: ``K`` predicted top-1 affordances (arg-max of the logits).
        values: ``{"AUC", "aIOU", "SIM", "MAE"}`` -> ``[K]`` float64 (AUC and
            aIOU in percent, NaN where undefined).
        index: ``[K]`` int64 the dataset item of each pair.
        source: where they came from ("evaluated", "cache" or a file path).
        seconds: the evaluation's time (0 when unknown).
    """

    key: ResultsKey | None
    model: str
    images: tuple[str, ...]
    clouds: tuple[str, ...]
    objects: tuple[str, ...]
    affordances: tuple[str, ...]
    predicted: tuple[str, ...]
    values: dict[str, np.ndarray]
    index: np.ndarray
    source: str = "evaluated"
    seconds: float = 0.0

    def __post_init__(self) -> None:
        size = len(self.images)
        columns = {"clouds": self.clouds, "objects": self.objects, "affordances": self.affordances, "predicted": self.predicted}
        columns.update({name: self.values.get(name, ()) for name in METRIC_NAMES})
        columns["index"] = self.index
        wrong = {name: len(column) for name, column in columns.items() if len(column) != size}
        if wrong:
            raise InputError(f"results: {size} images but column lengths {wrong}")
        self.values = {name: np.asarray(self.values[name], dtype=np.float64) for name in METRIC_NAMES}
        self.index = np.asarray(self.index, dtype=np.int64)

    @classmethod
    def from_samples(
        cls, samples: Sequence[Mapping[str, Any]], *, key: ResultsKey | None = None, model: str = "", source: str = "evaluated",
        seconds: float = 0.0,
    ) -> SplitResults:
        """From ``iag-eval``'s per-sample records (:attr:`iag.evaluation.eval_result.EvalResult.samples`); None metrics are NaN."""

        def number(value: Any) -> float:
            return math.nan if value is None else float(value)

        return cls(
            key=key,
            model=model,
            images=tuple(str(s["image"]) for s in samples),
            clouds=tuple(str(s["cloud"]) for s in samples),
            objects=tuple(str(s["object"]) for s in samples),
            affordances=tuple(str(s["affordance"]) for s in samples),
            predicted=tuple(str(s["predicted_affordance"]) for s in samples),
            values={name: np.array([number(s[name]) for s in samples], dtype=np.float64) for name in METRIC_NAMES},
            index=np.array([int(s["index"]) for s in samples], dtype=np.int64),
            source=source,
            seconds=seconds,
        )

    def __len__(self) -> int:
        return len(self.images)

    # -- names -------------------------------------------------------------

    @cached_property
    def image_names(self) -> tuple[str, ...]:
        """The image file stems (``Img_Test_Bag_lift_1``), as the explorer names images."""
        return tuple(Path(p).stem for p in self.images)

    @cached_property
    def cloud_names(self) -> tuple[str, ...]:
        return tuple(Path(p).stem for p in self.clouds)

    @cached_property
    def pair_keys(self) -> tuple[tuple[str, str], ...]:
        """(image name, cloud name) of every pair: what two results of one split share."""
        return tuple(zip(self.image_names, self.cloud_names))

    # -- tables ------------------------------------------------------------

    @cached_property
    def overall(self) -> dict[str, float]:
        """The split's figures, as :func:`iag.evaluation.metrics.summarize` (and ``iag-eval``) computes them."""
        return summarize(self.values)

    @cached_property
    def per_affordance(self) -> dict[str, dict[str, float]]:
        return grouped_metrics(self.values, self.affordances, AFFORDANCES)

    @cached_property
    def per_object(self) -> dict[str, dict[str, float]]:
        return grouped_metrics(self.values, self.objects, OBJECTS)

    def overall_line(self, baseline: Mapping[str, float] | None = None) -> str:
        """``AUC 94.92 · aIOU 62.45 · SIM 0.810 · MAE 0.110``, the decimals of ``iag-eval``'s tables.

        With ``baseline`` (e.g. the clean figures of a corrupted run), each
        value is followed by its change, ``AUC 84.10 (-6.25)``.
        """
        parts = []
        for name in METRIC_NAMES:
            text = f"{name} {format_metric(name, self.overall[name])}"
            if baseline is not None:
                change = self.overall[name] - baseline[name]
                shown = format_metric(name, change)
                text += f" ({'+' if change >= 0 and shown != '-' else ''}{shown})"
            parts.append(text)
        return " · ".join(parts)

    @cached_property
    def confusion(self) -> Confusion:
        """The confusion matrix of the predicted top-1 against the true affordance, and the accuracy."""
        present = set(self.affordances) | set(self.predicted)
        labels = [name for name in AFFORDANCES if name in present]
        labels += sorted(present - set(labels))  # a class index beyond the 17 names, as iag-eval records it
        where = {name: i for i, name in enumerate(labels)}
        counts = np.zeros((len(labels), len(labels)), dtype=np.int64)
        np.add.at(counts, ([where[a] for a in self.affordances], [where[p] for p in self.predicted]), 1)
        accuracy = float(np.trace(counts) / counts.sum()) if counts.sum() else math.nan
        return Confusion(tuple(labels), counts, accuracy)

    # -- ranking -----------------------------------------------------------

    def select(self, object_class: str = ALL, affordance: str = ALL) -> np.ndarray:
        """``[K]`` bool: the pairs of ``object_class`` and ``affordance`` (:data:`ALL` keeps every one)."""
        keep = np.ones(len(self), dtype=bool)
        if object_class != ALL:
            keep &= np.asarray(self.objects, dtype=object) == object_class
        if affordance != ALL:
            keep &= np.asarray(self.affordances, dtype=object) == affordance
        return keep

    def ranked(self, metric: str, *, worst_first: bool = True, object_class: str = ALL, affordance: str = ALL) -> np.ndarray:
        """Positions of the selected pairs ordered by ``metric``.

        Worst first is lowest first for AUC, aIOU and SIM and highest first
        for MAE; best first the reverse. Pairs where the metric is undefined
        (NaN) come last either way; ties keep dataset order.
        """
        flip = lower_is_better(metric) == worst_first  # sort descending
        positions = np.flatnonzero(self.select(object_class, affordance))
        values = self.values[metric][positions]
        undefined = np.isnan(values)
        order_key = np.where(undefined, 0.0, -values if flip else values)
        return positions[np.lexsort((positions, order_key, undefined))]

    def rows(self, positions: Sequence[int], metric_order: Sequence[str] = METRIC_NAMES) -> list[dict[str, Any]]:
        """Table rows of ``positions``: rank (1-based), image, cloud, object, affordance, the metrics, predicted."""
        rows = []
        for rank, i in enumerate(positions, start=1):
            row = {"rank": rank, "image": self.image_names[i], "cloud": self.cloud_names[i], "object": self.objects[i],
                   "affordance": self.affordances[i]}
            row.update({name: float(self.values[name][i]) for name in metric_order})
            row["predicted"] = self.predicted[i]
            rows.append(row)
        return rows

    def csv_text(self, positions: Sequence[int]) -> str:
        """:meth:`rows` as CSV, values at full precision (undefined ones empty)."""
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        header = ["rank", "image", "cloud", "object", "affordance", *METRIC_NAMES, "predicted"]
        writer.writerow(header)
        for row in self.rows(positions):
            cells = []
            for name in header:
                value = row[name]
                if name in METRIC_NAMES:
                    value = "" if math.isnan(value) else repr(value)
                cells.append(value)
            writer.writerow(cells)
        return buffer.getvalue()

    # -- saving ------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """Columns as JSON values (NaN as None), with the key."""
        return {
            "format": CACHE_FORMAT,
            "key": None if self.key is None else asdict(self.key),
            "model": self.model,
            "seconds": self.seconds,
            "images": list(self.images),
            "clouds": list(self.clouds),
            "objects": list(self.objects),
            "affordances": list(self.affordances),
            "predicted": list(self.predicted),
            "index": self.index.tolist(),
            "values": {name: [None if math.isnan(v) else float(v) for v in self.values[name]] for name in METRIC_NAMES},
        }

    @classmethod
    def from_dict(cls, document: Mapping[str, Any], *, source: str) -> SplitResults:
        """The inverse of :meth:`to_dict`; raises KeyError / TypeError / ValueError on a malformed document."""
        if document.get("format") != CACHE_FORMAT:
            raise ValueError(f"format {document.get('format')!r}, expected {CACHE_FORMAT!r}")
        key = document["key"]
        return cls(
            key=None if key is None else ResultsKey(**key),
            model=str(document["model"]),
            images=tuple(map(str, document["images"])),
            clouds=tuple(map(str, document["clouds"])),
            objects=tuple(map(str, document["objects"])),
            affordances=tuple(map(str, document["affordances"])),
            predicted=tuple(map(str, document["predicted"])),
            values={name: np.array([math.nan if v is None else float(v) for v in document["values"][name]]) for name in METRIC_NAMES},
            index=np.asarray(document["index"], dtype=np.int64),
            source=source,
            seconds=float(document.get("seconds", 0.0)),
        )


