"""What the Results tab shows and the settings its parts share.
"""

from __future__ import annotations

from dataclasses import dataclass

from iag.evaluation.metrics import format_metric
from iag.evaluation.results import SplitResults

__all__ = ["ShownResults", "cell", "ROWS_SHOWN", "DIFFERENT_SHOWN", "CLEAN", "ORDERS", "CHARTS", "EXPORT_SCALE", "MAX_UPLOAD_NOTE"]


ROWS_SHOWN = 10  # rows of the ranked table in the sidebar (the CSV has them all)
DIFFERENT_SHOWN = 8
CLEAN = "none (clean)"
ORDERS = ("worst first", "best first")
CHARTS = ("per affordance", "per object", "per-pair histogram", "confusion matrix", "two models")
EXPORT_SCALE = 2.5  # paper-style PNG: 250 dpi
MAX_UPLOAD_NOTE = "at most 20 MB"


@dataclass(frozen=True)
class ShownResults:
    """The results on show: the model's, a clean baseline for a corrupted run, a second model's."""

    results: SplitResults
    clean: SplitResults | None = None
    other: SplitResults | None = None


def cell(metric: str, value: float) -> str:
    """One metric's value with the digits iag-eval prints."""
    return format_metric(metric, value)
