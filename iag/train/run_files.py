"""A run folder's files: ``log.jsonl`` (one JSON per step and per epoch) and ``curves.png``.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any


from iag.atomic import atomic_path, atomic_write_text
from iag.errors import OutputError
from iag.train.config import TrainConfig

log = logging.getLogger(__name__)


def _read_log(path: Path) -> list[dict[str, Any]]:
    """The complete JSON lines of ``log.jsonl`` (a line cut short by a kill is dropped)."""
    if not path.is_file():
        return []
    records = []
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(record, dict):
            records.append(record)
    return records


def plot_curves(path: str | Path, records: Sequence[Mapping[str, Any]]) -> None:
    """Draw the training losses per step and validation AUC / aIOU per epoch to a PNG, atomically."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    steps = [r for r in records if r.get("kind") == "step"]
    epochs = [r for r in records if r.get("kind") == "epoch" and r.get("val")]
    figure = Figure(figsize=(11, 4), dpi=100)
    FigureCanvasAgg(figure)  # a private canvas: no pyplot, no global figure state
    losses, metrics = figure.subplots(1, 2)
    x = [r["step"] for r in steps]
    for key, colour in (("loss", "black"), ("heatmap", "tab:red"), ("ce", "tab:blue"), ("kl", "tab:green")):
        losses.plot(x, [r[key] for r in steps], color=colour, linewidth=1, label="total" if key == "loss" else key)
    losses.set_xlabel("step")
    losses.set_ylabel("loss (sum over pairs)")
    losses.set_title("training losses")
    if steps:
        losses.legend(loc="upper right", fontsize="small")
    e = [r["epoch"] for r in epochs]
    for key, colour in (("AUC", "tab:purple"), ("aIOU", "tab:orange")):
        values = [r["val"].get(key) for r in epochs]
        metrics.plot(e, [math.nan if v is None else v for v in values], marker="o", color=colour, label=key)
    metrics.set_xlabel("epoch")
    metrics.set_ylabel("percent")
    metrics.set_title("validation")
    if epochs:
        metrics.legend(loc="lower right", fontsize="small")
    figure.tight_layout()
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format="png")


class RunFiles:
    """Rank 0's writes to the run folder; on other ranks every method does nothing."""

    def __init__(self, run_dir: Path, enabled: bool):
        self.run_dir = run_dir
        self.enabled = enabled
        self.last = run_dir / "last.pt"
        self.best = run_dir / "best.pt"
        self.log_path = run_dir / "log.jsonl"
        self.curves = run_dir / "curves.png"
        self.records: list[dict[str, Any]] = []
        self._handle = None

    def start(self, config: TrainConfig, resumed_step: int | None, completed_epochs: int) -> None:
        if not self.enabled:
            return
        atomic_write_text(self.run_dir / "train_config.json", json.dumps(config.to_dict(), indent=1) + "\n")
        for stale in self.run_dir.glob(".*.tmp"):
            stale.unlink(missing_ok=True)  # left by a killed write; the real files are whole
        if resumed_step is not None:
            # Drop what came after the checkpoint: those steps run again.
            kept = [
                r for r in _read_log(self.log_path)
                if (r.get("kind") == "step" and r.get("step", math.inf) <= resumed_step)
                or (r.get("kind") == "epoch" and r.get("epoch", math.inf) <= completed_epochs)
                or (r.get("kind") in ("start", "resume") and r.get("step", math.inf) <= resumed_step)
            ]
            self.records = kept
            atomic_write_text(self.log_path, "".join(json.dumps(r) + "\n" for r in kept))
        else:
            self.records = []
            atomic_write_text(self.log_path, "")
        self._handle = open(self.log_path, "a", encoding="utf-8")

    def write(self, record: dict[str, Any]) -> None:
        if not self.enabled or self._handle is None:
            return
        self.records.append(record)
        try:
            self._handle.write(json.dumps(record, allow_nan=False) + "\n")
            self._handle.flush()
        except OSError as exc:  # a full disk: say which file, as a checkpoint write would
            raise OutputError(f"{self.log_path}: write failed ({exc.strerror or exc})") from None

    def plot(self) -> None:
        if self.enabled:
            plot_curves(self.curves, self.records)

    def close(self) -> None:
        if self._handle is not None:
            handle, self._handle = self._handle, None
            try:
                handle.close()
            except OSError:  # every record was flushed; a failed one was reported by write()
                log.debug("closing %s failed", self.log_path, exc_info=True)


def finite_or_none(value: float | int) -> float | int | None:
    if isinstance(value, int):
        return value
    return float(value) if value is not None and math.isfinite(value) else None
