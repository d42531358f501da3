"""Results: a whole split in the browser, to find where a model succeeds and where it fails.

For the open dataset's setting, its test split, a model and a corruption:

- "Evaluate" runs the PIAD protocol of ``iag-eval`` (the same code, pairs
  and metrics, :mod:`iag.results`) in a background thread, with a progress
  bar (pairs done / total, time left) and "Cancel"; the tab's other panels
  keep grounding meanwhile. Results are kept in memory and on disk, keyed by
  the checkpoint's content hash, the data folder, setting, split and
  corruption, so coming back is instant. "Load results" reads what
  ``iag-eval --out ... --save-predictions`` wrote (a path on the server, or
  an upload) and refuses one made on another dataset, split or checkpoint.
- The overall figures in one line, with the digits ``iag-eval`` prints.
- Charts: the chosen metric per affordance and per object, the histogram of
  per-pair values, the confusion matrix of the predicted top-1 affordance.
- Ranked pairs, worst or best first, filtered by object and affordance;
  "Open pair" / "Open worst pair" show one in the main view exactly as the
  Input tab's lists would (its image, boxes, cloud, heatmap, ground truth).
- Two models: per-pair differences, the pairs where they differ most, a
  scatter of one against the other.
- A corruption (any kind and level of
  ``iag-eval --corrupt``), with the drop against the clean figures.
- Downloads: each chart as a paper-style PNG, the ranked table as CSV.

:class:`ResultsPanel` holds the logic and the controls; its methods are what
the buttons call, so tests drive it without a browser.

Why one module of this length: it is one panel, its controls built top to bottom in the
order the user reads them with each callback beside the control it serves; the work behind
them lives in :mod:`iag.results` and :mod:`iag.result_charts`.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import viser

from iag.constants import AFFORDANCES, OBJECTS
from iag.data.corrupt import CORRUPTIONS, DEFAULT_LEVELS
from iag.errors import IagError, InputError
from iag.evaluation.metrics import METRIC_NAMES, format_metric
from iag.render import figure_to_image
from iag.evaluation.result_charts import confusion_chart, group_bars, pair_scatter, value_histogram
from iag.evaluation.results import (
    ALL,
    CheckpointFile,
    PairDifferences,
    ResultsCache,
    ResultsKey,
    SplitResults,
    compare_results,
    default_cache_dir,
    evaluate_split,
    parse_eval_results,
    read_eval_results,
    results_key,
)

from explorer.catalog import CloudItem
from explorer.changes import Change
from explorer.panels import escape_markdown, user_event
from explorer.panels.dataset import PairOpener
from explorer.panels.export import export_name, figure_png
from explorer.panels.robustness import LEVEL_RANGES
from explorer.session import ClientSession
from explorer.studies.controller import study_state
from explorer.uploads import safe_name

__all__ = ["ResultsSources", "ResultsPanel", "build_results_panel", "results_panel", "ROWS_SHOWN", "CHARTS", "CLEAN"]

log = logging.getLogger(__name__)

ROWS_SHOWN = 10  # rows of the ranked table in the sidebar (the CSV has them all)
DIFFERENT_SHOWN = 8
CLEAN = "none (clean)"
ORDERS = ("worst first", "best first")
CHARTS = ("per affordance", "per object", "per-pair histogram", "confusion matrix", "two models")
_EXPORT_SCALE = 2.5  # paper-style PNG: 250 dpi
_MAX_UPLOAD_NOTE = "at most 20 MB"


@dataclass
class ResultsSources:
    """What the Results tab shares between browser tabs: each model's checkpoint file, and the cache.

    ``roots`` are the folders whose files the "Results file" path field may
    read (the data folder, the cache, the folder the server started in):
    anyone who can reach the app types that path, so it must not open any
    file the server can read. Other files come as uploads.
    """

    checkpoints: dict[str, CheckpointFile]
    cache: ResultsCache
    roots: tuple[Path, ...] = ()

    @classmethod
    def open(cls, names, paths, cache_dir: str | Path | None = None, *, data: str | Path | None = None) -> ResultsSources:
        """``cache_dir`` None: the user's cache folder (:func:`iag.results.default_cache_dir`); ``data`` the data folder."""
        folder = default_cache_dir() if cache_dir is None else Path(cache_dir)
        roots = tuple(Path(p).expanduser().resolve() for p in (data, folder, Path.cwd()) if p is not None)
        return cls({name: CheckpointFile(path) for name, path in zip(names, paths)}, ResultsCache(folder), roots)

    def readable(self, text: str) -> Path:
        """The file typed as ``text`` (relative: to the server's starting folder), if it lies under one of :attr:`roots`.

        Raises:
            InputError: the file lies elsewhere (a link out of the roots counts as elsewhere); the message says where
                the field may read and that an upload reads any file.
        """
        path = Path(text.strip()).expanduser()
        start = self.roots[-1] if self.roots else Path.cwd()
        resolved = (path if path.is_absolute() else start / path).resolve()
        if any(resolved.is_relative_to(root) for root in self.roots):
            return resolved
        where = ", ".join(f"`{root}`" for root in self.roots)
        raise InputError(
            f"{path}: the path field reads only files under the data folder, the results cache or the folder "
            f"iag-explore started in ({where}), since anyone who reaches the app can type a path; "
            "upload the file instead, or move it there"
        )


def _sources(session: ClientSession) -> ResultsSources | None:
    return getattr(session.context, "results_sources", None)


@dataclass(frozen=True)
class _Shown:
    """The results on show: the model's, a clean baseline for a corrupted run, a second model's."""

    results: SplitResults
    clean: SplitResults | None = None
    other: SplitResults | None = None


def _eta(done: int, total: int, seconds: float) -> str:
    if done <= 0:
        return "starting ..."
    left = seconds / done * (total - done)
    return f"{done} / {total} pairs · about {left:.0f} s left" if done < total else f"{total} / {total} pairs"


def _cell(metric: str, value: float) -> str:
    return format_metric(metric, value)


class ResultsPanel:
    """The Results tab of one browser tab: controls, the results on show, the background evaluation."""

    def __init__(self, gui: viser.GuiApi, session: ClientSession):
        self.session = session
        self.context = session.context
        self.sources = _sources(session)
        self.catalog = self.context.catalog
        self.lock = threading.RLock()
        self.shown: _Shown | None = None
        self.differences: PairDifferences | None = None
        self.opened: int | None = None  # position of the pair opened in the main view
        self.evaluations = 0  # finished evaluations (tests wait on it)
        self._job: threading.Thread | None = None
        self._cancel = threading.Event()
        self._build(gui)

    # ------------------------------------------------------------------ controls

    def _build(self, gui: viser.GuiApi) -> None:
        names = self.context.model_names
        with gui.add_folder("Split results"):
            if self.catalog is None or self.sources is None:
                self.what = gui.add_markdown("No dataset is open: results need a dataset (`--data`).")
            else:
                self.what = gui.add_markdown(
                    f"**{escape_markdown(self.catalog.root.name)}** / {self.catalog.setting}, test split, "
                    "as `iag-eval` evaluates it."
                )
            self.model = gui.add_dropdown("Model", names, initial_value=self.session.state.model, visible=len(names) > 1)
            self.corruption = gui.add_dropdown("Corruption", (CLEAN, *CORRUPTIONS), hint="as iag-eval --corrupt KIND:LEVEL")
            low, high, step = LEVEL_RANGES["partial"]
            self.level = gui.add_slider("Level", low, high, step, DEFAULT_LEVELS["partial"], visible=False)
            self.seed = gui.add_number("Seed", 0, min=0, max=1_000_000, step=1, visible=False, hint="iag-eval --seed")
            self.evaluate_button = gui.add_button("Evaluate", icon=viser.Icon.PLAYER_PLAY)
            self.cancel_button = gui.add_button("Cancel", icon=viser.Icon.PLAYER_STOP, color="red", visible=False)
            self.progress = gui.add_progress_bar(0.0, visible=False, animated=False)
            self.progress_text = gui.add_markdown("")
            self.path = gui.add_text("Results file", "", hint="RESULTS.json written by iag-eval --out: a path on the server, under the data folder, the results cache or the folder iag-explore started in (upload other files)")
            self.load_button = gui.add_button("Load results", icon=viser.Icon.FILE_IMPORT)
            self.upload_button = gui.add_upload_button(
                "Upload results (.json)", icon=viser.Icon.UPLOAD, mime_type="application/json", hint=_MAX_UPLOAD_NOTE
            )
            self.overall = gui.add_markdown("No results yet: **Evaluate**, or load iag-eval's results.")
        with gui.add_folder("Charts") as self.charts_folder:
            self.metric = gui.add_dropdown("Metric", METRIC_NAMES, initial_value="AUC", hint="of the charts and the ranking")
            blank = np.full((40, 160, 3), 255, dtype=np.uint8)
            self.bars_affordance = gui.add_image(blank, label="per affordance", format="png")
            self.bars_object = gui.add_image(blank, label="per object", format="png")
            self.histogram = gui.add_image(blank, label="per pair", format="png")
            self.confusion = gui.add_image(blank, label="predicted top-1 vs true affordance", format="png")
        with gui.add_folder("Ranked pairs"):
            self.order = gui.add_dropdown("Order", ORDERS)
            self.object_filter = gui.add_dropdown("Object", (ALL,))
            self.affordance_filter = gui.add_dropdown("Affordance", (ALL,))
            self.table = gui.add_markdown("")
            self.rank = gui.add_number("Rank", 1, min=1, max=1, step=1)
            self.open_button = gui.add_button("Open pair", icon=viser.Icon.EYE)
            self.open_worst_button = gui.add_button("Open worst pair", icon=viser.Icon.ALERT_TRIANGLE)
            self.opened_text = gui.add_markdown("")
            self.back_button = gui.add_button("Back to results", icon=viser.Icon.ARROW_BACK, visible=False)
        with gui.add_folder("Two models", expand_by_default=False, visible=len(names) > 1):
            others = tuple(n for n in names if n != self.session.state.model) or names
            self.against = gui.add_dropdown("Against", others)
            self.compare_button = gui.add_button("Compare the models", icon=viser.Icon.ARROWS_DIFF)
            self.compare_text = gui.add_markdown("")
            self.scatter = gui.add_image(blank, label="per-pair AUC", format="png", visible=False)
            self.different = gui.add_markdown("")
            self.different_rank = gui.add_number("Rank (most different)", 1, min=1, max=1, step=1)
            self.open_different_button = gui.add_button("Open this pair", icon=viser.Icon.EYE)
        with gui.add_folder("Export", expand_by_default=False):
            self.chart_choice = gui.add_dropdown("Chart", CHARTS)
            self.chart_button = gui.add_button("Download chart (PNG)", icon=viser.Icon.DOWNLOAD)
            self.csv_button = gui.add_button("Download ranked table (CSV)", icon=viser.Icon.FILE_DOWNLOAD)
        self._wire()

    def _wire(self) -> None:
        @self.corruption.on_update
        def _(event) -> None:
            kind = self.corruption.value
            clean = kind == CLEAN
            self.level.visible = self.seed.visible = not clean
            if not clean:
                low, high, step = LEVEL_RANGES[kind]
                self.level.min, self.level.max, self.level.step = low, high, step
                self.level.value = DEFAULT_LEVELS[kind]

        @self.evaluate_button.on_click
        def _(event) -> None:
            self.start_evaluation()

        @self.cancel_button.on_click
        def _(event) -> None:
            self.cancel()

        @self.load_button.on_click
        def _(event) -> None:
            self.load_path(self.path.value)

        @self.upload_button.on_upload
        def _(event) -> None:
            upload = self.upload_button.value
            self.load_upload(upload.content, upload.name)

        for control in (self.metric, self.order, self.object_filter, self.affordance_filter):
            control.on_update(lambda event: self._redraw(charts=event.target is self.metric) if user_event(event) else None)

        @self.open_button.on_click
        def _(event) -> None:
            self.open_rank(int(self.rank.value))

        @self.open_worst_button.on_click
        def _(event) -> None:
            self.open_worst()

        @self.back_button.on_click
        def _(event) -> None:
            self.back()

        @self.compare_button.on_click
        def _(event) -> None:
            self.start_comparison(self.against.value)

        @self.open_different_button.on_click
        def _(event) -> None:
            self.open_different(int(self.different_rank.value))

        @self.chart_button.on_click
        def _(event) -> None:
            self.download_chart(self.chart_choice.value)

        @self.csv_button.on_click
        def _(event) -> None:
            self.download_csv()

    # ------------------------------------------------------------------ keys

    def corruption_setting(self) -> tuple[str | None, int]:
        kind = self.corruption.value
        if kind == CLEAN:
            return None, 0
        return f"{kind}:{float(self.level.value):g}", int(self.seed.value)

    def key(self, model: str | None = None, corruption: str | None = None, seed: int = 0) -> ResultsKey:
        """The key of ``model`` (default: the chosen one) on the open dataset's test split."""
        if self.catalog is None or self.sources is None:
            raise InputError("results: no dataset is open (start iag-explore with --data)")
        model = model or self.model.value
        try:
            checkpoint = self.sources.checkpoints[model]
        except KeyError:
            raise InputError(f"model {model!r}: its checkpoint file is not known; results need one") from None
        return results_key(checkpoint, self.catalog.root, self.catalog.setting, corruption=corruption, seed=seed)

    # ------------------------------------------------------------------ evaluation

    @property
    def running(self) -> bool:
        job = self._job
        return job is not None and job.is_alive()

    def start_evaluation(self, model: str | None = None) -> threading.Thread | None:
        """Evaluate (or take from the cache) the chosen model and corruption, in the background.

        A corrupted run also gets the clean figures (cached or evaluated first), for the drop.
        """
        model = model or self.model.value
        corruption, seed = self.corruption_setting()
        try:
            key = self.key(model, corruption, seed)
            wanted = [key] if corruption is None else [key.clean(), key]
        except IagError as exc:
            self.session.notify("Not evaluated", str(exc), error=True)
            return None

        def done(found: list[SplitResults]) -> None:
            clean = found[0] if corruption is not None else None
            self.show(found[-1], clean=clean)

        return self._start(model, wanted, done, "Evaluating")

    def start_comparison(self, other: str) -> threading.Thread | None:
        """Evaluate (or take from the cache) ``other`` on the pairs on show, then the per-pair differences."""
        with self.lock:
            shown = self.shown
        if shown is None:
            self.session.notify("Nothing to compare", "evaluate or load the first model's results first", error=True)
            return None
        base = shown.results.key
        try:
            key = self.key(other, base.corruption if base else None, base.seed if base else 0)
        except IagError as exc:
            self.session.notify("Not compared", str(exc), error=True)
            return None

        def done(found: list[SplitResults]) -> None:
            with self.lock:
                current = self.shown
            if current is None:
                return
            try:
                compare_results(current.results, found[0])
            except IagError as exc:
                self.session.notify("Not compared", str(exc), error=True)
                return
            self.show(current.results, clean=current.clean, other=found[0])

        return self._start(other, [key], done, "Evaluating the second model")

    def _start(self, model: str, keys: list[ResultsKey], done: Callable[[list[SplitResults]], None], what: str):
        with self.lock:
            if self.running:
                self.session.notify("Evaluation running", "wait for it to finish, or cancel it")
                return None
            self._cancel = threading.Event()
            cancel = self._cancel
            self._job = threading.Thread(
                target=self._run, args=(model, keys, done, what, cancel), daemon=True,
                name=f"results-{self.session.client.client_id}",
            )
            self.evaluate_button.disabled = self.compare_button.disabled = True
            self.cancel_button.visible = True
            self.progress.value, self.progress.visible, self.progress.animated = 0.0, True, True
            self.progress_text.content = f"{what} ..."
            self._job.start()
            return self._job

    def _run(self, model: str, keys: list[ResultsKey], done, what: str, cancel: threading.Event) -> None:
        grounder = self.context.grounder(model)
        started = time.perf_counter()
        found: list[SplitResults] = []
        try:
            for step, key in enumerate(keys, start=1):
                part = f"{what} ({step} of {len(keys)}: {'clean' if key.corruption is None else key.corruption})" if len(keys) > 1 else what
                begun = time.perf_counter()

                def progress(done_pairs: int, total: int, part: str = part, begun: float = begun) -> None:
                    self.progress.animated = False
                    self.progress.value = min(100.0, 100.0 * done_pairs / max(1, total))
                    self.progress_text.content = f"{part}: {_eta(done_pairs, total, time.perf_counter() - begun)}"

                results = evaluate_split(
                    grounder.model, key, cache=self.sources.cache, model_name=model, device=grounder.device,
                    progress=progress, cancelled=cancel.is_set,
                )
                if results is None:
                    self.progress_text.content = "Cancelled: the figures shown are unchanged."
                    return
                found.append(results)
            self.evaluations += 1
            seconds = time.perf_counter() - started
            cached = all(r.source == "cache" for r in found)
            self.progress_text.content = (
                f"From the cache ({self.sources.cache.folder}) in {seconds:.1f} s." if cached
                else f"Evaluated {len(found[-1])} pairs in {seconds:.1f} s (cached for next time)."
            )
            done(found)
        except IagError as exc:
            self.progress_text.content = ""
            self.session.notify("Not evaluated", str(exc), error=True)
        except Exception as exc:  # the tab stays usable whatever went wrong
            log.exception("evaluation failed")
            self.progress_text.content = ""
            self.session.notify("Not evaluated", f"{type(exc).__name__}: {exc}", error=True)
        finally:
            self.progress.visible = False
            self.cancel_button.visible = False
            self.evaluate_button.disabled = self.compare_button.disabled = False

    def cancel(self) -> None:
        """Stop the running evaluation after its current step; what is shown stays."""
        self._cancel.set()

    def wait(self, timeout: float = 120.0) -> bool:
        """Block until no evaluation runs; False on timeout (tests)."""
        job = self._job
        if job is not None:
            job.join(timeout)
        return not self.running

    # ------------------------------------------------------------------ loading

    def load_path(self, text: str) -> bool:
        """Read ``iag-eval``'s results at ``text`` (a path on the server); a bad file notifies and changes nothing."""
        if not str(text).strip():
            self.session.notify("Results not loaded", "type the path of iag-eval's RESULTS.json first", error=True)
            return False
        if self.sources is None:
            self.session.notify("Results not loaded", "no dataset is open (start iag-explore with --data)", error=True)
            return False
        try:
            path = self.sources.readable(str(text))
        except IagError as exc:
            self.session.notify("Results not loaded", str(exc), error=True)
            return False
        return self._load(lambda expected, checkpoint: read_eval_results(path, expected, model=self.model.value,
                                                                        checkpoint=checkpoint))

    def load_upload(self, content: bytes, name: str) -> bool:
        """The same for an uploaded file (its name only labels it)."""
        label = safe_name(name)
        try:
            text = bytes(content).decode("utf-8")
        except UnicodeDecodeError:
            self.session.notify("Results not loaded", f"{label}: not a UTF-8 text file, expected iag-eval's RESULTS.json", error=True)
            return False
        return self._load(lambda expected, checkpoint: parse_eval_results(text, label, expected, model=self.model.value,
                                                                         checkpoint=checkpoint))

    def _load(self, read) -> bool:
        try:
            expected = self.key()
            checkpoint = self.sources.checkpoints[self.model.value].path
            results = read(expected, checkpoint)
        except IagError as exc:
            self.session.notify("Results not loaded", str(exc), error=True)
            return False
        self.sources.cache.put(results, disk=False)
        clean = self.sources.cache.get(results.key.clean()) if results.key.corruption is not None else None
        self.progress_text.content = f"Loaded {len(results)} pairs from `{escape_markdown(Path(results.source).name)}`."
        self.show(results, clean=clean)
        return True

    # ------------------------------------------------------------------ showing

    def show(self, results: SplitResults, *, clean: SplitResults | None = None, other: SplitResults | None = None) -> None:
        """Put ``results`` on show (with a clean baseline and a second model) and redraw everything."""
        with self.lock:
            self.shown = _Shown(results, clean, other)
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

    @staticmethod
    def _chart(name: str, shown: _Shown, metric: str, scale: float = 1.0):
        """The matplotlib figure of chart ``name`` (:data:`CHARTS`) for what is shown; ``scale`` 1 for the sidebar."""
        results, clean = shown.results, shown.clean
        overall = results.overall[metric]
        if name == "per affordance":
            return group_bars(results.per_affordance, metric, title=f"{metric} per affordance", overall=overall,
                              clean=clean.per_affordance if clean is not None else None, scale=scale)
        if name == "per object":
            return group_bars(results.per_object, metric, title=f"{metric} per object", overall=overall,
                              clean=clean.per_object if clean is not None else None, scale=scale)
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

    def _draw_charts(self, shown: _Shown, metric: str) -> None:
        for name, handle in (("per affordance", self.bars_affordance), ("per object", self.bars_object),
                             ("per-pair histogram", self.histogram), ("confusion matrix", self.confusion)):
            handle.image = figure_to_image(self._chart(name, shown, metric))
        self.confusion.label = f"predicted top-1 vs true affordance: accuracy {100 * shown.results.confusion.accuracy:.1f}%"

    def _draw_table(self, results: SplitResults, metric: str) -> None:
        positions = self.ranked()
        self.rank.max = max(1, len(positions))
        if self.rank.value > self.rank.max:
            self.rank.value = 1
        head = "| # | image | cloud | AUC | aIOU | SIM | MAE | top-1 |\n|---|---|---|---|---|---|---|---|\n"
        lines = []
        for row in results.rows(positions[:ROWS_SHOWN]):
            values = " | ".join(_cell(m, row[m]) for m in METRIC_NAMES)
            lines.append(f"| {row['rank']} | {escape_markdown(row['image'])} | {escape_markdown(row['cloud'])} | {values} | "
                         f"{escape_markdown(row['predicted'])} |")
        shown = f"{len(positions)} pair(s), {self.order.value} by {metric}"
        self.table.content = shown + ("\n\n" + head + "\n".join(lines) if lines else "")

    def _draw_comparison(self, shown: _Shown, metric: str) -> None:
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
                f"| {rank} | {escape_markdown(results.image_names[i])} | {_cell(metric, differences.first[i])} | "
                f"{_cell(metric, differences.second[i])} | {_cell(metric, differences.difference[i])} |"
            )
        self.different.content = f"Pairs where the models differ most in {metric}:\n\n" + "\n".join(lines)

    # ------------------------------------------------------------------ opening a pair

    def open_rank(self, rank: int) -> bool:
        """Open the pair at ``rank`` (1-based) of the ranked list in the main view."""
        positions = self.ranked()
        if not 1 <= rank <= len(positions):
            self.session.notify("No such rank", f"rank {rank}: the ranked list has {len(positions)} pair(s)", error=True)
            return False
        return self.open_position(int(positions[rank - 1]), f"rank {rank} of {len(positions)}, {self.order.value} by {self.metric.value}")

    def open_worst(self) -> bool:
        """Open the worst pair of the chosen metric and filters."""
        with self.lock:
            shown = self.shown
        if shown is None:
            self.session.notify("No results", "evaluate or load results first", error=True)
            return False
        positions = shown.results.ranked(self.metric.value, worst_first=True, object_class=self.object_filter.value,
                                         affordance=self.affordance_filter.value)
        if not len(positions):
            self.session.notify("No pairs", "no pair matches the filters", error=True)
            return False
        return self.open_position(int(positions[0]), f"the worst of {len(positions)} by {self.metric.value}")

    def open_different(self, rank: int) -> bool:
        """Open the pair at ``rank`` of the two models' most different pairs."""
        differences = self.differences
        if differences is None:
            self.session.notify("No comparison", "compare the models first", error=True)
            return False
        order = differences.most_different()
        if not 1 <= rank <= len(order):
            self.session.notify("No such rank", f"rank {rank}: {len(order)} pair(s)", error=True)
            return False
        return self.open_position(int(order[rank - 1]), f"rank {rank} of the most different pairs")

    def open_position(self, position: int, how: str) -> bool:
        """Show pair ``position`` in the main view through the Input tab's own path (image, boxes, cloud, heatmap)."""
        with self.lock:
            shown = self.shown
        if shown is None:
            return False
        results = shown.results
        opener = self.session.panel_data.get(PairOpener)
        if opener is None or self.catalog is None:
            self.session.notify("Cannot open the pair", "no dataset browser in this tab", error=True)
            return False
        try:
            image = self.catalog.image(results.image_names[position])
            cloud = self._cloud_item(results.clouds[position])
        except IagError as exc:
            self.session.notify("Cannot open the pair", str(exc), error=True)
            return False
        studies = study_state(self.session)
        if studies.request is not None:
            studies.close()  # a study replaces the main view; the pair is shown there
        state = self.session.state
        if results.model in self.context.model_names and state.model != results.model:
            state.set_model(results.model)
            self.session.changed(Change.MODEL)
        opener.open(image, cloud)
        values = " · ".join(f"{m} {_cell(m, results.values[m][position])}" for m in METRIC_NAMES)
        corrupted = results.key is not None and results.key.corruption is not None
        note = "  \nThe main view shows the clean cloud (Studies › Robustness corrupts it)." if corrupted else ""
        with self.lock:
            self.opened = position
            self.opened_text.content = (
                f"**Opened** {how}: `{image.name}` with `{Path(results.clouds[position]).stem}`  \n{values} · "
                f"predicted {escape_markdown(results.predicted[position])}, true {escape_markdown(results.affordances[position])}"
                f"{note}"
            )
            self.back_button.visible = True
            self.charts_folder.expand_by_default = False
            self.charts_folder.visible = False
        return True

    def _cloud_item(self, recorded: str) -> CloudItem | None:
        """The catalog's cloud for a path ``iag-eval`` recorded: the same path, the same file, or the same name."""
        path = Path(recorded)
        for candidate in (path, path.resolve()):
            try:
                return self.catalog.cloud(candidate)
            except IagError:
                pass
        named = [c for c in self.catalog.clouds if c.name == path.stem and c.split == "Test"]
        return named[0] if named else None

    def back(self) -> None:
        """Back to the results overview (the charts and the ranked list)."""
        with self.lock:
            self.opened = None
            self.opened_text.content = ""
            self.back_button.visible = False
            self.charts_folder.visible = True

    # ------------------------------------------------------------------ downloads

    def chart_png(self, name: str) -> bytes:
        """Chart ``name`` (see :data:`CHARTS`) as a paper-style PNG."""
        with self.lock:
            shown = self.shown
        if shown is None:
            raise InputError("no results on show: evaluate or load them first")
        return figure_png(self._chart(name, shown, self.metric.value, _EXPORT_SCALE))

    def download_chart(self, name: str) -> bool:
        try:
            content = self.chart_png(name)
        except IagError as exc:
            self.session.notify("Not exported", str(exc), error=True)
            return False
        self.session.client.send_file_download(export_name(f"results {name} {self.metric.value}", ".png"), content,
                                               save_immediately=True)
        return True

    def download_csv(self) -> bool:
        """The whole ranked list (chosen metric, order, filters) as CSV."""
        with self.lock:
            shown = self.shown
        if shown is None:
            self.session.notify("Not exported", "no results on show: evaluate or load them first", error=True)
            return False
        content = shown.results.csv_text(self.ranked()).encode("utf-8")
        self.session.client.send_file_download(export_name(f"results ranked {self.metric.value}", ".csv"), content,
                                               save_immediately=True)
        return True


def results_panel(session: ClientSession) -> ResultsPanel | None:
    """The tab's :class:`ResultsPanel`, once built."""
    found = session.panel_data.get(ResultsPanel)
    return found if isinstance(found, ResultsPanel) else None


def build_results_panel(gui: viser.GuiApi, session: ClientSession) -> None:
    session.shared(ResultsPanel, lambda: ResultsPanel(gui, session))
