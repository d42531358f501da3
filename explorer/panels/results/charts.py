"""The Results tab's charts: per affordance, per object, the per-pair histogram, the confusion matrix, two
models.

A part of :class:`~explorer.panels.results.panel.ResultsPanel` (a mixin): it works on the panel's shared
state and controls (``self.shown``, ``self.lock``, ``self.session``, the control handles).
"""

from __future__ import annotations

import math

import numpy as np

from iag.errors import InputError
from iag.render import figure_to_image
from iag.evaluation.result_charts import confusion_chart, group_bars, pair_scatter, value_histogram
from iag.evaluation.results import compare_results

from explorer.panels.results.shown import ShownResults, DIFFERENT_SHOWN, CHARTS

__all__ = ["ResultsCharts", "fit_axis_to_data"]


def fit_axis_to_data(figure, values, metric: str) -> tuple[float, float]:
    """Narrow a bar chart's value axis to the span of ``values`` (bars of 83 to 100 are not drawn on 0 to 100),
    with a margin, inside the metric's own range; the value labels move to the new right edge. The limits set."""
    finite = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=np.float64)
    axes = figure.axes[0]
    if finite.size == 0:
        return axes.get_xlim()
    top = 100.0 if metric in ("AUC", "aIOU") else 1.0
    low, high = float(finite.min()), float(finite.max())
    margin = max(0.08 * (high - low), 0.02 * top)
    low, high = max(0.0, low - margin), min(top, high + margin)
    axes.set_xlim(low, high)
    for text in axes.texts:  # the value beside each bar
        text.set_x(high)
    return low, high


def _bar_values(groups, metric: str, overall: float, clean) -> list[float]:
    values = [figures.get(metric, math.nan) for figures in groups.values()] + [overall]
    if clean is not None:
        values += [figures.get(metric, math.nan) for figures in clean.values()]
    return values


class ResultsCharts:
    """Draws the charts of what is on show."""

    @staticmethod
    def _chart(name: str, shown: ShownResults, metric: str, scale: float = 1.0):
        """The matplotlib figure of chart ``name`` (:data:`CHARTS`) for what is shown; ``scale`` 1 for the sidebar."""
        results, clean = shown.results, shown.clean
        overall = results.overall[metric]
        if name in ("per affordance", "per object"):
            groups = results.per_affordance if name == "per affordance" else results.per_object
            behind = None if clean is None else (clean.per_affordance if name == "per affordance" else clean.per_object)
            figure = group_bars(groups, metric, title=f"{metric} {name}", overall=overall, clean=behind, scale=scale)
            fit_axis_to_data(figure, _bar_values(groups, metric, overall, behind), metric)
            return figure
        if name == "per-pair histogram":
            return value_histogram(results.values[metric], metric, title=f"{metric} of {len(results)} pairs", scale=scale)
        if name == "confusion matrix":
            confusion = results.confusion
            return confusion_chart(confusion.labels, confusion.counts, confusion.accuracy, scale=scale)
        if name == "two models":
            if shown.other is None:
                raise InputError("two models: compare the models first")
            auc = compare_results(results, shown.other, "AUC")
            order = compare_results(results, shown.other, metric).most_different()
            return pair_scatter(auc.first, auc.second, "AUC", names=(results.model, shown.other.model),
                                highlight=order[:DIFFERENT_SHOWN].tolist(), scale=scale)
        raise InputError(f"chart {name!r}: expected one of {', '.join(CHARTS)}")

    def _draw_charts(self, shown: ShownResults, metric: str) -> None:
        for name, handle in (("per affordance", self.bars_affordance), ("per object", self.bars_object),
                             ("per-pair histogram", self.histogram), ("confusion matrix", self.confusion)):
            handle.image = figure_to_image(self._chart(name, shown, metric))
        self.confusion.label = f"predicted top-1 vs true affordance: accuracy {100 * shown.results.confusion.accuracy:.1f}%"
