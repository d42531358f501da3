"""Does the interaction image decide which region is grounded? Measured on a test split.

For every test cloud whose class affords two or more actions with clearly
different ground-truth maps (SIM between the two label columns below 0.5),
the cloud is grounded through each test image of that class showing one of
those actions. A trial succeeds when the heatmap from an image of action
``a`` is more similar (SIM) to the cloud's column ``a`` than to its column
``b``. Prints one JSON object with the success rate, per class and overall.

    python benchmarks/image_decides.py --data assets/synthpiad --checkpoint assets/demo_model.pt
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from itertools import combinations
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import iag  # noqa: E402
from iag.constants import AFFORDANCE_INDEX  # noqa: E402
from iag.data.piad_dataset import PiadDataset  # noqa: E402
from iag.inference import Grounder  # noqa: E402
from iag.data.io import load_image, read_cloud_with_labels, read_labelme_boxes  # noqa: E402


def sim(p: np.ndarray, t: np.ndarray) -> float:
    """PIAD's SIM: histogram intersection of the two maps normalised to sum 1."""
    p = p / max(p.sum(), 1e-12)
    t = t / max(t.sum(), 1e-12)
    return float(np.minimum(p, t).sum())


def measure(data: str, setting: str, checkpoint: str | None, threshold: float = 0.5, limit: int = 0) -> dict:
    grounder = Grounder(iag.load_model(checkpoint))
    dataset = PiadDataset(data, setting, split="test")
    images: dict[str, dict[str, list[tuple[str, str]]]] = defaultdict(lambda: defaultdict(list))
    clouds: dict[str, set[str]] = defaultdict(set)
    for i in range(len(dataset)):
        item = dataset[i]
        images[item["object_class"]][item["affordance_name"]].append((item["image_path"], item["box_path"]))
        clouds[item["object_class"]].update(item["cloud_paths"])

    prepared_images: dict[str, object] = {}
    trials = defaultdict(lambda: [0, 0])  # class -> [successes, trials]
    for cls in tqdm(sorted(clouds), desc="classes"):
        for cloud_path in sorted(clouds[cls]):
            loaded = read_cloud_with_labels(cloud_path)
            cloud = grounder.prepare_cloud(loaded.points)
            for a, b in combinations(sorted(images[cls]), 2):
                col_a, col_b = loaded.labels[:, AFFORDANCE_INDEX[a]], loaded.labels[:, AFFORDANCE_INDEX[b]]
                if col_a.max() <= 0 or col_b.max() <= 0 or sim(col_a, col_b) >= threshold:
                    continue
                for shown, other, col_shown, col_other in ((a, b, col_a, col_b), (b, a, col_b, col_a)):
                    paths = images[cls][shown][: limit or None]
                    batch = []
                    for image_path, box_path in paths:
                        if image_path not in prepared_images:
                            prepared_images[image_path] = grounder.prepare_image(
                                load_image(image_path), read_labelme_boxes(box_path)
                            )
                        batch.append(prepared_images[image_path])
                    for result in grounder.ground_many(batch, cloud):
                        trials[cls][1] += 1
                        trials[cls][0] += sim(result.heatmap, col_shown) > sim(result.heatmap, col_other)
    total_ok = sum(v[0] for v in trials.values())
    total = sum(v[1] for v in trials.values())
    return {
        "data": data, "setting": setting, "checkpoint": checkpoint, "sim_threshold": threshold,
        "trials": total, "successes": total_ok, "success_rate": total_ok / total if total else float("nan"),
        "per_class": {k: {"trials": v[1], "success_rate": v[0] / v[1]} for k, v in sorted(trials.items())},
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True)
    parser.add_argument("--setting", default="Seen")
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--threshold", type=float, default=0.5, help="SIM between the two columns below this")
    parser.add_argument("--limit", type=int, default=0, help="at most this many images per action (0: all)")
    parser.add_argument("--threads", type=int, default=0)
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    print(json.dumps(measure(args.data, args.setting, args.checkpoint, args.threshold, args.limit), indent=2))


if __name__ == "__main__":
    main()
