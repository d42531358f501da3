"""The results cache: in memory and on disk, keyed by :class:`~iag.evaluation.results.keys.ResultsKey`, written atomically."""

from __future__ import annotations

import json
import logging
import threading
from collections import OrderedDict
from pathlib import Path

from iag.atomic import atomic_write_text
from iag.errors import InputError
from iag.evaluation.results.keys import ResultsKey
from iag.evaluation.results.split import SplitResults

log = logging.getLogger(__name__)


class ResultsCache:
    """Split results in memory (the last ``memory`` of them) and on disk, one JSON file per :class:`ResultsKey`.

    A damaged or foreign cache file is a miss (logged), replaced at the next
    :meth:`put`. Writes are atomic. ``folder=None`` keeps memory only.
    """

    def __init__(self, folder: str | Path | None = None, *, memory: int = 16):
        self.folder = None if folder is None else Path(folder).expanduser()
        self.memory = memory
        self._items: OrderedDict[ResultsKey, SplitResults] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = 0  # from memory or disk (tests read them)
        self.disk_hits = 0

    def path(self, key: ResultsKey) -> Path | None:
        return None if self.folder is None else self.folder / "results" / key.file_name()

    def peek(self, key: ResultsKey) -> SplitResults | None:
        """In memory only (cheap, for redraws)."""
        with self._lock:
            return self._items.get(key)

    def get(self, key: ResultsKey) -> SplitResults | None:
        with self._lock:
            found = self._items.get(key)
            if found is not None:
                self._items.move_to_end(key)
                self.hits += 1
                return found
        path = self.path(key)
        if path is None or not path.is_file():
            return None
        try:
            document = json.loads(path.read_text(encoding="utf-8"))
            found = SplitResults.from_dict(document, source="cache")
            if found.key != key:
                raise ValueError(f"holds the results of {found.key}, not {key}")
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, ValueError, InputError) as exc:
            log.warning("%s: unusable cache file, evaluating again (%s: %s)", path, type(exc).__name__, exc)
            return None
        with self._lock:
            self.hits += 1
            self.disk_hits += 1
        self._remember(found)
        return found

    def put(self, results: SplitResults, *, disk: bool = True) -> None:
        """Keep ``results`` under its key (on disk too unless ``disk`` is False, e.g. for a loaded file)."""
        if results.key is None:
            raise InputError("results: no key to cache them under")
        self._remember(results)
        path = self.path(results.key)
        if disk and path is not None:
            try:
                atomic_write_text(path, json.dumps(results.to_dict(), allow_nan=False))
            except OSError as exc:  # OutputError included: a cache that cannot be written is only slower
                log.warning("%s: results not cached on disk (%s)", path, exc)

    def _remember(self, results: SplitResults) -> None:
        with self._lock:
            self._items[results.key] = results
            self._items.move_to_end(results.key)
            while len(self._items) > self.memory:
                self._items.popitem(last=False)
