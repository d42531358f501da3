"""Charts of a split's results (:class:`iag.evaluation.results.SplitResults`), drawn headless with matplotlib.

- :func:`group_bars`: a metric per affordance or per object (the paper's
  Tab. C.2 as a chart, one bar a row, the value beside it), the split's
  figure as a dashed line, optionally the
  clean figures behind a corrupted run's bars;
- :func:`value_histogram`: the per-pair values of a metric;
- :func:`confusion_chart`: the predicted top-1 affordance against the true
  one, rows normalised, counts written in, the accuracy in the title;
- :func:`pair_scatter`: one model's per-pair values against another's.

Each returns a matplotlib :class:`~matplotlib.figure.Figure` on the Agg
canvas (no display needed): :func:`iag.render.figure_to_image` makes it an
array, ``figure.savefig`` a PNG
(:func:`explorer.panels.export.figure_png` in the explorer). ``scale`` multiplies the pixel size, so the
same chart serves a sidebar (1) and a paper-style export (e.g. 2.5).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np

from iag.evaluation.metrics import TABLE_DECIMALS, format_metric

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["group_bars", "value_histogram", "confusion_chart", "pair_scatter", "METRIC_LABELS"]

METRIC_LABELS = {"AUC": "AUC (%)", "aIOU": "aIOU (%)", "SIM": "SIM", "MAE": "MAE"}
_BAR = "#c8281e"  # the explorer's brand red
_CLEAN = "#bbbbbb"
_BASE_DPI = 100


def _figure(width: float, height: float, scale: float) -> Figure:
    # matplotlib is imported by the first chart: the explorer, which imports this module, need not wait for it.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(width, height), dpi=_BASE_DPI * scale, facecolor="white")
    FigureCanvasAgg(figure)
    return figure


def _limits(metric: str, values: np.ndarray) -> tuple[float, float]:
    if metric in ("AUC", "aIOU"):
        return 0.0, 100.0
    if metric == "SIM":
        return 0.0, 1.0
    top = float(np.nanmax(values)) if np.isfinite(values).any() else 1.0
    return 0.0, max(0.05, 1.1 * top)


def group_bars(
    groups: Mapping[str, Mapping[str, float]],
    metric: str,
    *,
    title: str,
    overall: float | None = None,
    clean: Mapping[str, Mapping[str, float]] | None = None,
    scale: float = 1.0,
) -> Figure:
    """Horizontal bars of ``metric`` per group, in the groups' order, top down; pair counts beside the names.

    Args:
        groups: ``{name: figures}`` as :func:`iag.evaluation.metrics.grouped_metrics` gives.
        metric: AUC, aIOU, SIM or MAE.
        title: the chart's title.
        overall: the split's figure, drawn as a dashed line.
        clean: the clean figures of the same groups, drawn as grey bars behind (a corrupted run's drop).
    """
    names = list(groups)
    values = np.array([groups[n].get(metric, math.nan) for n in names], dtype=np.float64)
    height = 0.19 * len(names) + 0.9
    figure = _figure(4.0, height, scale)
    # Horizontal bars, one row per group: the names stay readable in a narrow sidebar.
    axes = figure.add_axes((0.36, 0.55 / height, 0.5, 1.0 - 0.95 / height))
    y = np.arange(len(names))
    if clean is not None:
        behind = np.array([clean.get(n, {}).get(metric, math.nan) for n in names], dtype=np.float64)
        axes.barh(y, np.nan_to_num(behind), height=0.8, color=_CLEAN, label="clean", zorder=1)
    axes.barh(y, np.nan_to_num(values), height=0.55 if clean is not None else 0.72, color=_BAR, zorder=2,
              label="corrupted" if clean is not None else None)
    low, high = _limits(metric, values)
    for row, value in zip(y, values):
        axes.text(high, row, format_metric(metric, value), va="center", ha="left", fontsize=6.5)
    if overall is not None and math.isfinite(overall):
        axes.axvline(overall, color="black", linestyle="--", linewidth=0.8, zorder=3)
    axes.set_xlim(low, high)
    axes.set_ylim(len(names) - 0.5, -0.5)  # the first group on top
    axes.set_yticks(y)
    counts = [int(groups[n].get("pairs", 0)) for n in names]
    axes.set_yticklabels([f"{n} ({c})" for n, c in zip(names, counts)], fontsize=7)
    axes.tick_params(axis="x", labelsize=7)
    axes.set_xlabel(METRIC_LABELS[metric], fontsize=8)
    shown = f" (all: {format_metric(metric, overall)}, dashed)" if overall is not None and math.isfinite(overall) else ""
    figure.text(0.02, 1.0 - 0.12 / height, title + shown, fontsize=8.5, va="top")
    axes.spines[["top", "right"]].set_visible(False)
    axes.grid(axis="x", linewidth=0.3, zorder=0)
    if clean is not None:
        axes.legend(fontsize=6.5, frameon=False, loc="lower right", bbox_to_anchor=(1.25, 1.0), ncols=2, borderaxespad=0.0)
    return figure


def value_histogram(values: np.ndarray, metric: str, *, title: str, bins: int = 20, scale: float = 1.0) -> Figure:
    """A histogram of the per-pair ``values`` (undefined ones left out, counted in the title), with the mean."""
    values = np.asarray(values, dtype=np.float64)
    defined = values[~np.isnan(values)]
    figure = _figure(4.0, 2.6, scale)
    axes = figure.add_axes((0.14, 0.18, 0.82, 0.68))
    low, high = _limits(metric, values)
    axes.hist(defined, bins=np.linspace(low, high, bins + 1), color=_BAR, edgecolor="white", linewidth=0.4)
    if defined.size:
        mean = float(defined.mean())
        axes.axvline(mean, color="black", linestyle="--", linewidth=0.8)
        right = mean > low + 0.6 * (high - low)  # the label goes where there is room
        axes.text(mean, axes.get_ylim()[1] * 0.95, f" mean {mean:.{TABLE_DECIMALS[metric]}f} " , fontsize=7, va="top",
                  ha="right" if right else "left")
    undefined = values.size - defined.size
    axes.set_title(title + (f" ({undefined} undefined)" if undefined else ""), fontsize=9)
    axes.set_xlabel(METRIC_LABELS[metric], fontsize=8)
    axes.set_ylabel("pairs", fontsize=8)
    axes.tick_params(labelsize=7)
    axes.spines[["top", "right"]].set_visible(False)
    return figure


def confusion_chart(labels: Sequence[str], counts: np.ndarray, accuracy: float, *, title: str = "Top-1 affordance",
                    scale: float = 1.0) -> Figure:
    """Rows: the true affordance; columns: the predicted one; cells coloured by the row's share, counts written in."""
    counts = np.asarray(counts, dtype=np.int64)
    size = len(labels)
    rows = counts.sum(axis=1, keepdims=True)
    share = np.divide(counts, rows, out=np.zeros(counts.shape, dtype=np.float64), where=rows > 0)
    side = max(3.2, 0.28 * size + 1.6)
    figure = _figure(side, side, scale)
    axes = figure.add_axes((0.24, 0.22, 0.72, 0.68))
    axes.imshow(share, cmap="Reds", vmin=0.0, vmax=1.0, interpolation="nearest")
    font = 7 if size <= 12 else 5.5
    for r in range(size):
        for c in range(size):
            if counts[r, c]:
                axes.text(c, r, str(counts[r, c]), ha="center", va="center", fontsize=font,
                          color="white" if share[r, c] > 0.6 else "black")
    axes.set_xticks(range(size))
    axes.set_yticks(range(size))
    axes.set_xticklabels(labels, rotation=60, ha="right", fontsize=font + 0.5)
    axes.set_yticklabels(labels, fontsize=font + 0.5)
    axes.set_xlabel("predicted", fontsize=8)
    axes.set_ylabel("true", fontsize=8)
    shown = "-" if math.isnan(accuracy) else f"{100 * accuracy:.1f}%"
    axes.set_title(f"{title}: accuracy {shown} of {int(counts.sum())} pairs", fontsize=9)
    return figure


def pair_scatter(first: np.ndarray, second: np.ndarray, metric: str, *, names: tuple[str, str], title: str = "",
                 highlight: Sequence[int] = (), scale: float = 1.0) -> Figure:
    """``second`` against ``first`` per pair, the diagonal dashed; ``highlight`` pairs ringed (e.g. the most different)."""
    first, second = np.asarray(first, dtype=np.float64), np.asarray(second, dtype=np.float64)
    figure = _figure(3.4, 3.4, scale)
    axes = figure.add_axes((0.17, 0.15, 0.78, 0.74))
    low, high = _limits(metric, np.concatenate([first, second]))
    axes.plot([low, high], [low, high], color="black", linestyle="--", linewidth=0.8)
    axes.scatter(first, second, s=6, color=_BAR, alpha=0.6, linewidths=0)
    picked = [i for i in highlight if 0 <= i < first.size]
    if picked:
        axes.scatter(first[picked], second[picked], s=40, facecolors="none", edgecolors="black", linewidths=0.8)
    axes.set_xlim(low, high)
    axes.set_ylim(low, high)
    axes.set_xlabel(f"{names[0]}: {METRIC_LABELS[metric]}", fontsize=8)
    axes.set_ylabel(f"{names[1]}: {METRIC_LABELS[metric]}", fontsize=8)
    axes.tick_params(labelsize=7)
    axes.set_title(title or f"per-pair {metric}", fontsize=9)
    return figure
