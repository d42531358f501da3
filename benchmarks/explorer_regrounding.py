"""How long the explorer takes to re-ground after a box or image change, on this machine.

    python benchmarks/explorer_regrounding.py [--data DIR] [--checkpoint CKPT | --config demo|published] [--repeats 30] [--threads N]

Grounds one dataset sample through the same state object the app uses, then
moves the object box, or brings a new image, ``repeats`` times and prints the
median and 95th percentile of the server time per re-grounding, as JSON, with
torchvision's resnet18 batch-1 forward measured in the same run at the same
threads (one call after each re-grounding, so that a drift of the machine's
speed reaches both) and each median's ratio to it.
Without ``--checkpoint`` the model has fresh weights of ``--config``
(timings do not depend on the weights).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import iag  # noqa: E402
from iag.errors import IagError  # noqa: E402
from iag.inference import Grounder  # noqa: E402
from iag.network.model import IAG, IAGConfig  # noqa: E402

from explorer.server import DEFAULT_CHECKPOINT, DEFAULT_DATA, default_threads  # noqa: E402
from explorer.catalog import DatasetCatalog  # noqa: E402
from explorer.context import ExplorerContext  # noqa: E402
from explorer.state import ExplorerState  # noqa: E402

from timing import median_time  # noqa: E402 (benchmarks/timing.py, beside this script)

CONFIGS = {
    "published": IAGConfig(),
    "demo": IAGConfig(image_backbone="efficientnet_lite0", dim=128, point_width=0.25, group_scale=0.25, object_gate=True,
                      photo_object=True, body_cue=True, body_weight=0.5),
}


def _percentiles(values: list[float]) -> dict[str, float]:
    ordered = sorted(values)
    return {
        "median_ms": round(1000 * statistics.median(ordered), 1),
        "p95_ms": round(1000 * ordered[min(len(ordered) - 1, int(round(0.95 * (len(ordered) - 1))))], 1),
    }


def measure(context: ExplorerContext, repeats: int) -> dict[str, object]:
    catalog = context.catalog
    items = catalog.filter_images("Test") or list(catalog.images)
    state = ExplorerState(context)
    first = items[0]
    state.set_image(context.dataset_image(first))
    started = time.perf_counter()
    state.set_cloud(context.dataset_cloud(catalog.default_cloud(first)))
    encode = time.perf_counter() - started
    state.ground()
    width, height = state.image.size
    rng = np.random.default_rng(0)
    reference = _Resnet18Batch1()
    box_times, ground_times = [], []
    for _ in range(repeats):
        x1, y1 = rng.uniform(0, 0.5 * width), rng.uniform(0, 0.5 * height)
        started = time.perf_counter()
        state.set_box("object", (x1, y1, x1 + 0.4 * width, y1 + 0.4 * height))
        result = state.ground()
        box_times.append(time.perf_counter() - started)
        ground_times.append(result.seconds)
        reference.time("box_change")
    images = [context.dataset_image(item) for item in items[: max(2, min(len(items), 8))]]
    new_times, seen_times = [], []
    for k in range(repeats):
        # A new image: its own tensor (as an upload gets), so the trunk must run on it, and its keypoints not yet read.
        image = dataclasses.replace(images[k % len(images)], tensor=images[k % len(images)].tensor.clone(), body=[])
        started = time.perf_counter()
        state.set_image(image)
        state.ground()
        new_times.append(time.perf_counter() - started)
        reference.time("new_image")
    for k in range(repeats):
        image = images[k % len(images)]  # the same few images again: their feature maps are kept
        started = time.perf_counter()
        state.set_image(image)
        state.ground()
        seen_times.append(time.perf_counter() - started)
    report = {
        "box_change": _percentiles(box_times),
        "box_change_forward_only": _percentiles(ground_times),
        "new_image": _percentiles(new_times),
        "image_seen_before": _percentiles(seen_times),
        "resnet18_batch1_forward_ms": round(1000 * reference.median(), 1),
        "cloud_encoding_ms": round(1000 * encode, 1),
        "repeats": repeats,
        "torch_threads": torch.get_num_threads(),
    }
    for key in ("box_change", "new_image"):
        report[key]["resnet18_ms"] = round(1000 * reference.median(key), 1)
        report[key]["ratio_to_resnet18"] = round(report[key]["median_ms"] / report[key]["resnet18_ms"], 3)
    return report


class _Resnet18Batch1:
    """torchvision's resnet18 at batch 1 (fresh weights, inference mode), timed in turn with the explorer.

    One forward after each measured re-grounding: a drift of the machine's speed during the
    run reaches both, and each ratio divides by the resnet18 times taken beside it.
    """

    def __init__(self) -> None:
        import torchvision

        self.net = torchvision.models.resnet18(weights=None).eval()
        self.x = torch.randn(1, 3, 224, 224, generator=torch.Generator().manual_seed(0))
        self.times: dict[str, list[float]] = {}
        with torch.inference_mode():
            median_time(lambda: self.net(self.x), 2)  # warm-up

    def time(self, key: str) -> None:
        with torch.inference_mode():
            started = time.perf_counter()
            self.net(self.x)
            self.times.setdefault(key, []).append(time.perf_counter() - started)

    def median(self, key: str | None = None) -> float:
        values = self.times[key] if key is not None else [t for ts in self.times.values() for t in ts]
        return statistics.median(values)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python benchmarks/explorer_regrounding.py", description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--setting", default="Seen")
    parser.add_argument(
        "--checkpoint", type=Path, default=None, help=f"a model, e.g. {DEFAULT_CHECKPOINT} (default: fresh weights of --config)"
    )
    parser.add_argument("--config", choices=tuple(CONFIGS), default="demo")
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--threads", type=int, default=None, help="CPU threads (default: the app's, half the cores)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads or default_threads())
    try:
        if args.checkpoint is not None:
            model, name = iag.load_model(args.checkpoint), args.checkpoint.name
        else:
            torch.manual_seed(0)
            model, name = IAG(CONFIGS[args.config]).eval(), f"fresh {args.config}"
        context = ExplorerContext({"model": Grounder(model)}, DatasetCatalog.scan(args.data, args.setting))
        context.warm_up()
        report = {"model": name, "config": model.config.to_dict(), **measure(context, args.repeats)}
    except IagError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
