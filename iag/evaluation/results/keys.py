"""Results keys: the checkpoint's content hash, the data folder, setting, split and corruption."""

from __future__ import annotations

import hashlib
import json
import os
import threading
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from iag.data.corrupt import parse_corruption
from iag.errors import CheckpointError, InputError
from iag.evaluation.metrics import METRIC_NAMES

ALL = "all"  # the filter value that keeps every object / affordance
CACHE_FORMAT = "iag-explore split results 1"
MAX_RESULTS_BYTES = 200_000_000  # a results JSON larger than this is refused (PIAD's ~8k pairs take ~4 MB)
_HASH_CHUNK = 1 << 20


def lower_is_better(metric: str) -> bool:
    """True for MAE (an error), False for AUC, aIOU and SIM."""
    if metric not in METRIC_NAMES:
        raise InputError(f"metric: {metric!r}, expected one of {', '.join(METRIC_NAMES)}")
    return metric == "MAE"


# --------------------------------------------------------------------- keys


def file_sha256(path: str | Path) -> str:
    """The SHA-256 of a file's content, as hex."""
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as handle:
            for chunk in iter(lambda: handle.read(_HASH_CHUNK), b""):
                digest.update(chunk)
    except OSError as exc:
        raise CheckpointError(path, f"cannot read: {exc.strerror or exc}") from None
    return digest.hexdigest()


class CheckpointFile:
    """A checkpoint file as it was when its model was loaded: its content hash, computed on first use.

    The hash names the results of that model, so a file that changed since
    (retrained in place) must not lend its new hash to the old weights:
    :meth:`sha256` refuses when the size or modification time moved.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path).expanduser().resolve()
        stat = self._stat()
        self._seen = (stat.st_size, stat.st_mtime_ns)
        self._sha256: str | None = None
        self._lock = threading.Lock()

    def _stat(self) -> os.stat_result:
        try:
            return self.path.stat()
        except OSError as exc:
            raise CheckpointError(self.path, f"cannot read: {exc.strerror or exc}") from None

    def sha256(self) -> str:
        """The file's SHA-256 (hex).

        Raises:
            CheckpointError: the file changed on disk since it was loaded, or cannot be read.
        """
        with self._lock:
            stat = self._stat()
            if (stat.st_size, stat.st_mtime_ns) != self._seen:
                raise CheckpointError(
                    self.path, "changed on disk since the model was loaded; restart to evaluate the new weights"
                )
            if self._sha256 is None:
                self._sha256 = file_sha256(self.path)
            return self._sha256


def data_root(data: str | Path, setting: str) -> str:
    """The dataset folder (the one holding ``Seen/`` and ``Unseen/``) of ``data``, resolved, as text.

    ``iag-eval`` and the explorer accept the root or its setting folder; both
    name the same dataset here.
    """
    path = Path(data).expanduser().resolve()
    if path.name == setting and not (path / setting).is_dir():
        path = path.parent
    return str(path)


def corruption_label(corruption: str | tuple[str, float] | None) -> str | None:
    """``"kind:level"`` with the level as ``%g`` (e.g. ``"partial:0.5"``); None for the clean clouds."""
    if corruption is None:
        return None
    if isinstance(corruption, str):
        kind, level = parse_corruption(corruption)
    else:
        kind, level = parse_corruption(f"{corruption[0]}:{corruption[1]}")
    return f"{kind}:{level:g}"


@dataclass(frozen=True)
class ResultsKey:
    """What a split's results depend on; equal keys, equal results."""

    checkpoint_sha256: str
    data: str  # see data_root
    setting: str
    split: str = "test"
    corruption: str | None = None  # see corruption_label
    seed: int = 0  # of the corruption

    def clean(self) -> ResultsKey:
        """The same key without the corruption."""
        return replace(self, corruption=None, seed=0)

    def file_name(self) -> str:
        text = json.dumps(asdict(self), sort_keys=True)
        return hashlib.sha256(text.encode("utf-8")).hexdigest()[:40] + ".json"

    def describe(self) -> str:
        state = "clean" if self.corruption is None else f"{self.corruption} (seed {self.seed})"
        return f"{Path(self.data).name}/{self.setting} {self.split}, {state}, checkpoint {self.checkpoint_sha256[:12]}"


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/iag-explore`` (``~/.cache/iag-explore`` without it)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "iag-explore"


