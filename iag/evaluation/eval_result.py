"""What an evaluation gives: the metrics of every pair, the dataset's figures and the tables per affordance and per object."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from iag.constants import AFFORDANCES, OBJECTS
from iag.evaluation.metrics import METRIC_NAMES, format_table, grouped_metrics, summarize

__all__ = ["EvalResult"]


# Per-sample fields besides the metrics, in CSV column order.
SAMPLE_FIELDS = ("index", "pair", "object", "affordance", "predicted_affordance", "predicted_in_object", "predicted_object",
                 "image", "box", "cloud")
GROUP_FIELDS = ("pairs", "defined_pairs", *METRIC_NAMES)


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
        overall: dataset figures (see :func:`iag.evaluation.metrics.summarize`).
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
        return json_ready(
            {
                "overall": self.overall,
                "top1": self.top1,
                "per_affordance": self.per_affordance,
                "per_object": self.per_object,
                "samples": self.samples,
            }
        )


def json_ready(value: Any) -> Any:
    """Plain JSON values: NaN / inf become None, numpy scalars Python numbers, tuples lists."""
    if isinstance(value, Mapping):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, (np.floating, float)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, Path):
        return str(value)
    return value
