"""How often a model's object gate names a cloud's class: clean, and under PointCloud-C's seven corruptions.

Reads every PIAD point file of a setting (its Train and Test folders, or one of them), puts each through
the explorer's and ``iag-infer``'s path (``Grounder.prepare_cloud``: PIAD normalisation, resampling to
2048 points), and counts the clouds whose object-head arg-max is the class the file names. Then the same
for each PointCloud-C corruption at one level (seeded per cloud), as a user's partial scan, noisy capture
or other sampling would change the cloud. Needs a checkpoint with ``object_gate``. Prints one JSON object.

With ``--fit-temperature`` it also calibrates the object head: the temperature T (logits / T) on a grid from
0.5 to 8 that minimises the mean negative log-likelihood of the files' classes over all the clouds, the
clean and the seven corrupted conditions weighing alike (``IAGConfig.object_temperature``; the model's own
temperature is taken out first, so T is the one to set).

    python benchmarks/object_head.py --data data/synth_small_photo16 --checkpoint assets/demo_model.pt
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import iag  # noqa: E402
from iag.constants import OBJECTS  # noqa: E402
from iag.corrupt import corrupt, corruption_rng  # noqa: E402
from iag.corrupt_pointcloud_c import POINTCLOUD_C  # noqa: E402
from iag.inference import Grounder  # noqa: E402
from iag.io import normalize_cloud, read_piad_points  # noqa: E402
from iag.piad_files import find_setting_dir  # noqa: E402


def point_files(data: str, setting: str, splits: tuple[str, ...]) -> list[Path]:
    root = find_setting_dir(Path(data), setting) / "Point"
    return sorted(p for split in splits for p in (root / split).glob("*/*.txt"))


def measure(data: str, setting: str, checkpoint: str, splits: tuple[str, ...], level: int, seed: int,
            fit: bool = False) -> dict:
    model = iag.load_model(checkpoint)
    if model.object_head is None:
        raise SystemExit(f"{checkpoint}: this model has no object gate (IAGConfig.object_gate)")
    grounder = Grounder(model)
    files = point_files(data, setting, splits)
    if not files:
        raise SystemExit(f"{data}: no point files under {setting}/Point/{{{','.join(splits)}}}")
    clouds = [read_piad_points(path) for path in files]
    conditions = ["clean", *POINTCLOUD_C]
    right = {name: [] for name in conditions}
    per_class = {name: {} for name in conditions}
    logits = {name: [] for name in conditions}
    with torch.inference_mode():
        for k, cloud in enumerate(tqdm(clouds, desc="clouds", leave=False)):
            points, _, _ = normalize_cloud(cloud.points)
            for name in conditions:
                if name == "clean":
                    xyz = points
                else:
                    xyz, _ = corrupt(points, name, level, corruption_rng(seed, k))
                read = grounder.prepare_cloud(np.asarray(xyz, dtype=np.float32)).encoding.object_logits[0]
                logits[name].append(read * model.config.object_temperature)
                named = OBJECTS[int(read.argmax())]
                hit = named == cloud.object_class
                right[name].append(hit)
                per_class[name].setdefault(cloud.object_class, []).append(hit)
    shares = {name: float(np.mean(hits)) for name, hits in right.items()}
    corrupted = [shares[name] for name in POINTCLOUD_C]
    result = {
        "data": data, "setting": setting, "splits": list(splits), "checkpoint": checkpoint, "clouds": len(clouds),
        "level": level, "seed": seed, "object_top1": shares, "corrupted_mean": float(np.mean(corrupted)),
        "worst_class": {name: min(((float(np.mean(h)), c) for c, h in classes.items()))[::-1] for name, classes in per_class.items()},
    }
    if fit:
        classes = torch.tensor([OBJECTS.index(cloud.object_class) for cloud in clouds])
        result["temperature"] = fit_temperature({name: torch.stack(rows) for name, rows in logits.items()}, classes)
    return result


TEMPERATURES = np.exp(np.linspace(np.log(0.5), np.log(8.0), 81))


def pooled_nll(logits: dict[str, torch.Tensor], classes: torch.Tensor, t: float) -> float:
    """The mean over conditions of the mean ``-log softmax(logits / t)[class]`` (each condition ``[K, 23]``)."""
    return float(np.mean([torch.nn.functional.cross_entropy(rows.double() / t, classes).item() for rows in logits.values()]))


def fit_temperature(logits: dict[str, torch.Tensor], classes: torch.Tensor) -> dict:
    """The grid temperature of least pooled NLL, with the NLL at it and at 1 (the head as trained)."""
    nll = [pooled_nll(logits, classes, float(t)) for t in TEMPERATURES]
    best = int(np.argmin(nll))
    return {"fitted": round(float(TEMPERATURES[best]), 4), "nll_fitted": nll[best], "nll_at_1": pooled_nll(logits, classes, 1.0),
            "grid": [round(float(TEMPERATURES[0]), 4), round(float(TEMPERATURES[-1]), 4), len(TEMPERATURES)]}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="a PIAD-format folder")
    parser.add_argument("--setting", default="Seen", choices=("Seen", "Unseen"))
    parser.add_argument("--checkpoint", required=True, help="a checkpoint with an object gate")
    parser.add_argument("--splits", nargs="+", default=["Train", "Test"], choices=("Train", "Test"))
    parser.add_argument("--level", type=int, default=2, choices=range(5), help="PointCloud-C level, 0-4 (default: 2)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the corruptions")
    parser.add_argument("--fit-temperature", action="store_true",
                        help="also fit the object head's temperature (least NLL over the clean and corrupted clouds)")
    args = parser.parse_args(argv)
    print(json.dumps(measure(args.data, args.setting, args.checkpoint, tuple(args.splits), args.level, args.seed,
                             args.fit_temperature), indent=2))


if __name__ == "__main__":
    main()
