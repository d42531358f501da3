"""Evaluating a split in a background thread (``iag-eval``'s protocol), with progress and Cancel; comparing two
models.

A part of :class:`~explorer.panels.results.panel.ResultsPanel` (a mixin): it works on the panel's shared
state and controls (``self.shown``, ``self.lock``, ``self.session``, the control handles).
"""

from __future__ import annotations

import logging

import threading
import time
from collections.abc import Callable

from iag.errors import IagError, InputError
from iag.evaluation.results import ResultsKey, SplitResults, compare_results, evaluate_split, results_key

from explorer.panels.results.shown import CLEAN

__all__ = ["EvaluationJob", "eta"]

log = logging.getLogger(__name__)


def eta(done: int, total: int, seconds: float) -> str:
    """Pairs done of ``total`` and the time left, from ``seconds`` so far."""
    if done <= 0:
        return "starting ..."
    left = seconds / done * (total - done)
    return f"{done} / {total} pairs · about {left:.0f} s left" if done < total else f"{total} / {total} pairs"


class EvaluationJob:
    """The background evaluation of the chosen model and corruption (or a second model's)."""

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
                    self.progress_text.content = f"{part}: {eta(done_pairs, total, time.perf_counter() - begun)}"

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
                f"From the cache in {seconds:.1f} s." if cached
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
