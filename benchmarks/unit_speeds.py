"""Speeds the unit tests used to assert, measured here instead (a loaded CI machine fails time limits).

Prints one JSON object; each figure has the budget the test once held it to
and whether this run kept it (``within``). The exit status is 0 either way:
read the figures, and compare runs on the same machine.

- ``piad_metrics_2000x2048_s``: :func:`iag.evaluation.metrics.piad_metrics` on 2000
  heatmaps of 2048 points (vectorised; a per-pair scikit-learn loop takes tens
  of seconds). Budget 5 s.
- ``study12_seconds`` / ``study12_ground_seconds``: a 12-cloud study of the
  explorer (:func:`explorer.studies.run_study`) on the bundled SynthPIAD subset
  and demo model, server time and the batched forward passes, after a first
  run that encodes the clouds. Budget 2 s each.

    python benchmarks/unit_speeds.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from iag.evaluation.metrics import piad_metrics  # noqa: E402

from explorer.app import open_context  # noqa: E402
from explorer.server import DEFAULT_CHECKPOINT, DEFAULT_DATA  # noqa: E402
from explorer.state import ExplorerState  # noqa: E402
from explorer.studies import ManyClouds, run_study  # noqa: E402


def metrics_seconds(repeats: int) -> float:
    rng = np.random.default_rng(0)
    predictions = rng.random((2000, 2048)).astype(np.float32)
    truths = rng.random((2000, 2048)) ** 3
    piad_metrics(predictions[:10], truths[:10])  # warm-up
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        piad_metrics(predictions, truths)
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def study_seconds(repeats: int) -> tuple[float, float]:
    context = open_context(DEFAULT_DATA, "Seen", [DEFAULT_CHECKPOINT], "cpu", warm_up=False)
    state = ExplorerState(context)
    catalog = context.catalog
    image = next(item for item in catalog.images if item.split == "Test")
    state.set_image(context.dataset_image(image))
    state.set_cloud(context.dataset_cloud(catalog.clouds[0]))
    items = tuple((list(catalog.clouds) * 12)[:12])
    run_study(ManyClouds(items), context, state)  # encodes (once) and warms up
    studies = [run_study(ManyClouds(items), context, state) for _ in range(repeats)]
    return statistics.median(s.seconds for s in studies), statistics.median(s.ground_seconds for s in studies)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="runs per figure; the median is printed (default: 3)")
    args = parser.parse_args()
    figures = {}
    seconds = metrics_seconds(args.repeats)
    figures["piad_metrics_2000x2048_s"] = {"value": round(seconds, 3), "budget": 5.0, "within": seconds < 5.0}
    total, ground = study_seconds(args.repeats)
    figures["study12_seconds"] = {"value": round(total, 3), "budget": 2.0, "within": total < 2.0}
    figures["study12_ground_seconds"] = {"value": round(ground, 3), "budget": 2.0, "within": ground < 2.0}
    print(json.dumps(figures, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
