"""Putting results on show: the overall line, the ranked pairs (filtered, worst or best first), the two models'
differences.

A part of :class:`~explorer.panels.results.panel.ResultsPanel` (a mixin): it works on the panel's shared
state and controls (``self.shown``, ``self.lock``, ``self.session``, the control handles).
"""

from __future__ import annotations

import numpy as np

from iag.constants import AFFORDANCES, OBJECTS
from iag.evaluation.metrics import format_metric
from iag.render import figure_to_image
from iag.evaluation.results import ALL, SplitResults, compare_results

from explorer.glossary import term
from explorer.panels import escape_markdown
from explorer.panels.results.shown import ShownResults, ROWS_SHOWN, DIFFERENT_SHOWN, ORDERS, cell

__all__ = ["ResultsRanking", "wrappable", "short_cloud_name", "scrolling_table"]


def wrappable(name: str) -> str:
    """``name`` escaped for markdown, with a break opportunity after each ``_`` (so that a long PIAD name wraps)."""
    return escape_markdown(name).replace("\\_", "\\_\u200b")


def short_cloud_name(name: str) -> str:
    """A PIAD point file's name without its ``Point_{Split}_`` head (``Point_Test_Bag_3`` -> ``Bag_3``); others as given."""
    fields = name.split("_")
    return "_".join(fields[-2:]) if len(fields) >= 4 and fields[0] == "Point" else name


def scrolling_table(table: str) -> str:
    """A markdown table in a box of the sidebar's width that scrolls sideways on its own."""
    return f'\n\n<div style="overflow-x: auto; max-width: 100%">\n\n{table}\n\n</div>\n'


class ResultsRanking:
    """Ranks and tabulates the pairs on show."""

    def show(self, results: SplitResults, *, clean: SplitResults | None = None, other: SplitResults | None = None) -> None:
        """Put ``results`` on show (with a clean baseline and a second model) and redraw everything."""
        with self.lock:
            self.shown = ShownResults(results, clean, other)
            self.differences = None
            self.opened = None
            objects = [n for n in OBJECTS if n in set(results.objects)]
            affordances = [n for n in AFFORDANCES if n in set(results.affordances)]
            if self.object_filter.value not in objects:
                self.object_filter.value = ALL
            if self.affordance_filter.value not in affordances:
                self.affordance_filter.value = ALL
            self.object_filter.options = (ALL, *objects)
            self.affordance_filter.options = (ALL, *affordances)
            self._redraw(charts=True)

    def ranked(self) -> np.ndarray:
        """Positions of the pairs on show, by the chosen metric, order and filters."""
        with self.lock:
            shown = self.shown
        if shown is None:
            return np.zeros(0, dtype=np.int64)
        return shown.results.ranked(
            self.metric.value, worst_first=self.order.value == ORDERS[0],
            object_class=self.object_filter.value, affordance=self.affordance_filter.value,
        )

    def overall_line(self) -> str:
        with self.lock:
            shown = self.shown
        if shown is None:
            return ""
        baseline = shown.clean.overall if shown.clean is not None else None
        return shown.results.overall_line(baseline)

    def _redraw(self, *, charts: bool = False) -> None:
        with self.lock:
            shown = self.shown
            if shown is None:
                return
            results, metric = shown.results, self.metric.value
            key = results.key
            state = "clean" if key is None or key.corruption is None else f"{key.corruption}, seed {key.seed}"
            where = {"evaluated": "evaluated now", "cache": "from the cache"}.get(results.source, "from iag-eval's file")
            note = f"  \n{len(results)} pairs · model {escape_markdown(results.model)} · {state} · {where}"
            if shown.clean is not None:
                note += "  \nin brackets: the change against the clean clouds"
            self.overall.content = f"**{self.overall_line()}**{note}"
            if charts:
                self._draw_charts(shown, metric)
            self._draw_table(results, metric)
            self._draw_comparison(shown, metric)

    def _draw_table(self, results: SplitResults, metric: str) -> None:
        positions = self.ranked()
        self.rank.max = max(1, len(positions))
        if self.rank.value > self.rank.max:
            self.rank.value = 1
        # Metrics first (AUC leads), the pair last with names that wrap; the table scrolls on its own, not the sidebar.
        metrics = " | ".join(term(name) for name in ("AUC", "aIOU", "SIM", "MAE"))
        head = f"| # | {metrics} | top-1 | pair |\n|---|---|---|---|---|---|---|\n"
        lines = []
        for row in results.rows(positions[:ROWS_SHOWN]):
            values = " | ".join(cell(m, row[m]) for m in ("AUC", "aIOU", "SIM", "MAE"))
            lines.append(f"| {row['rank']} | {values} | {escape_markdown(row['predicted'])} | "
                         f"{wrappable(row['image'])} with {wrappable(short_cloud_name(row['cloud']))} |")
        shown = f"{len(positions)} pair(s), {self.order.value} by {metric}"
        self.table.content = shown + (scrolling_table(head + "\n".join(lines)) if lines else "")

    def _draw_comparison(self, shown: ShownResults, metric: str) -> None:
        if shown.other is None:
            self.compare_text.content = ""
            self.different.content = ""
            self.scatter.visible = False
            return
        differences = compare_results(shown.results, shown.other, metric)
        self.differences = differences
        first, second = shown.results.model, shown.other.model
        summary = differences.summary()
        self.compare_text.content = (
            f"{escape_markdown(second)} − {escape_markdown(first)} in {metric}: mean "
            f"{format_metric(metric, summary['mean'])} · better on {summary['better']}, worse on {summary['worse']} pairs"
        )
        order = differences.most_different()
        self.scatter.image = figure_to_image(self._chart("two models", shown, metric))
        self.scatter.visible = True
        self.different_rank.max = max(1, len(order))
        results = shown.results
        lines = ["| # | image | " + f"{escape_markdown(first)} | {escape_markdown(second)} | difference |", "|---|---|---|---|---|"]
        for rank, i in enumerate(order[:DIFFERENT_SHOWN], start=1):
            lines.append(
                f"| {rank} | {wrappable(results.image_names[i])} | {cell(metric, differences.first[i])} | "
                f"{cell(metric, differences.second[i])} | {cell(metric, differences.difference[i])} |"
            )
        self.different.content = f"Pairs where the models differ most in {metric}:" + scrolling_table("\n".join(lines))
