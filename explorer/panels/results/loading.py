"""Loading ``iag-eval``'s saved results: a path under the allowed folders, or an upload.

A part of :class:`~explorer.panels.results.panel.ResultsPanel` (a mixin): it works on the panel's shared
state and controls (``self.shown``, ``self.lock``, ``self.session``, the control handles).
"""

from __future__ import annotations

from pathlib import Path

from iag.errors import IagError
from iag.evaluation.results import parse_eval_results, read_eval_results

from explorer.panels import escape_markdown
from explorer.uploads import safe_name

__all__ = ["ResultsLoading"]


class ResultsLoading:
    """Reads iag-eval's RESULTS.json; a bad file notifies and changes nothing."""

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
