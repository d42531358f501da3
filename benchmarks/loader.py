"""Is data loading the bottleneck of training? Loader samples/s next to training samples/s.

Prints one JSON object: the DataLoader throughput of PIAD training items
(an image with its random crop, resized, plus ``pairs_per_image`` clouds) for
each ``--num-workers``, next to the throughput of training steps
(:func:`iag.train.train_step`: forward, loss, backward, Adam) at the same batch
size on a fixed batch, and their ratio. A ratio above 1 for some worker count
means the loader keeps up with training.

The data is ``--data DIR`` (a PIAD tree), or a generated one: SynthPIAD
(``iag.synth.generate_dataset``, ``--scale tiny|small``) when it is
installed, else a random PIAD-format tree with photo-sized JPEGs.

    python benchmarks/loader.py [--data DIR | --scale tiny] [--batch-size 4] [--model published|small]
                                [--num-workers 0 1 2] [--batches 12] [--steps 3] [--device auto]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from torch.utils.data import DataLoader

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from iag.constants import AFFORDANCES, OBJECT_AFFORDANCES  # noqa: E402
from iag.data.piad_dataset import PiadDataset  # noqa: E402
from iag.data.collate import collate  # noqa: E402
from iag.evaluation.evaluate import pick_device  # noqa: E402
from iag.train import TrainConfig, build_model, train_step  # noqa: E402

MODELS = {
    "published": {},
    "small": dict(image_backbone="mobilenet_v3_small", dim=64, point_width=0.125, group_scale=0.25),
}


def random_tree(root: Path, *, classes: int = 4, images_per_class: int = 16, clouds_per_class: int = 4, seed: int = 0) -> Path:
    """A PIAD-format Seen/ tree (no lists) of random clouds and smooth 640x480 JPEGs."""
    rng = np.random.default_rng(seed)
    base = root / "Seen"
    names = ["Bag", "Chair", "Mug", "Knife", "Bottle", "Table", "Door", "Hat"][:classes]
    yy, xx = np.mgrid[0:480, 0:640] / 640.0
    for cls in names:
        affordances = OBJECT_AFFORDANCES[cls]
        for n in range(1, clouds_per_class + 1):
            points = rng.normal(size=(2048, 3))
            labels = np.zeros((2048, len(AFFORDANCES)))
            for name in affordances:
                anchor = points[rng.integers(2048)]
                labels[:, AFFORDANCES.index(name)] = np.clip(1.2 - np.linalg.norm(points - anchor, axis=1), 0, 1)
            rows = [f"s{cls}{n} {cls} " + " ".join(f"{v:.6f}" for v in (*p, *lab)) for p, lab in zip(points, labels)]
            path = base / "Point" / "Train" / cls / f"Point_Train_{cls}_{n}.txt"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text("\n".join(rows) + "\n")
        for n in range(1, images_per_class + 1):
            affordance = affordances[n % len(affordances)]
            stem = f"Img_Train_{cls}_{affordance}_{n}"
            folder = base / "Img" / "Train" / cls / affordance
            folder.mkdir(parents=True, exist_ok=True)
            phase = rng.uniform(0, 6.3, size=3)
            pixels = np.stack([127 + 120 * np.sin(7 * xx * (c + 1) + 5 * yy + phase[c]) for c in range(3)], axis=-1)
            pixels += rng.normal(0, 8, size=pixels.shape)
            Image.fromarray(np.clip(pixels, 0, 255).astype(np.uint8)).save(folder / f"{stem}.jpg", quality=90)
            shapes = [{"label": "object", "points": [[300, 120], [560, 420]], "shape_type": "rectangle"},
                      {"label": "subject", "points": [[40, 30], [320, 470]], "shape_type": "rectangle"}]
            (folder / f"{stem}.json").write_text(json.dumps({"shapes": shapes, "imageWidth": 640, "imageHeight": 480}))
    return root


def make_data(args: argparse.Namespace, workdir: Path) -> tuple[Path, str]:
    if args.data is not None:
        return args.data, f"given: {args.data}"
    try:
        from iag.synth import generate_dataset
    except ImportError:
        return random_tree(workdir / "random"), "random PIAD-format tree (iag.synth.generate_dataset not available)"
    started = time.perf_counter()
    root = generate_dataset(workdir / "synth", scale=args.scale, seed=0, progress=False)
    return Path(root), f"SynthPIAD {args.scale} (generated in {time.perf_counter() - started:.1f} s)"


def loader_rate(dataset: PiadDataset, batch_size: int, workers: int, batches: int) -> dict[str, float]:
    """Images/s over ``batches`` batches after the first (worker start-up is reported apart)."""
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=True, num_workers=workers, collate_fn=collate,
                        generator=torch.Generator().manual_seed(0))
    started = time.perf_counter()
    done, first, epoch = 0, None, 0
    while done < batches + 1:
        dataset.set_epoch(epoch)
        for _ in loader:
            if first is None:
                first = time.perf_counter()
            done += 1
            if done == batches + 1:
                break
        epoch += 1
    elapsed = time.perf_counter() - first
    return {"samples_per_s": round(batches * batch_size / elapsed, 2), "first_batch_s": round(first - started, 3)}


def train_rate(dataset: PiadDataset, batch_size: int, model_name: str, steps: int, device: torch.device) -> dict[str, float]:
    config = TrainConfig(data="-", out="-", batch_size=batch_size, **MODELS[model_name])
    torch.manual_seed(0)
    model = build_model(config).to(device).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    batch = collate([dataset[i % len(dataset)] for i in range(batch_size)])
    train_step(model, optimizer, batch, device=device)  # warm-up
    times = []
    for _ in range(steps):
        if device.type == "cuda":
            torch.cuda.synchronize()
        started = time.perf_counter()
        train_step(model, optimizer, batch, device=device)  # .item() inside synchronises
        times.append(time.perf_counter() - started)
    step = statistics.median(times)
    return {"steps_per_s": round(1 / step, 3), "samples_per_s": round(batch_size / step, 2), "step_s": round(step, 4)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, help="a PIAD tree (default: generate one)")
    parser.add_argument("--scale", default="tiny", choices=("tiny", "small"), help="SynthPIAD scale when generating")
    parser.add_argument("--setting", default="Seen", choices=("Seen", "Unseen"))
    parser.add_argument("--batch-size", type=int, default=4, help="images per step (default: 4; the paper uses 16)")
    parser.add_argument("--model", default="published", choices=tuple(MODELS), help="architecture timed (default: published)")
    parser.add_argument("--num-workers", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--batches", type=int, default=12, help="loader batches timed per worker count")
    parser.add_argument("--steps", type=int, default=3, help="training steps timed (median)")
    parser.add_argument("--device", default="auto")
    parser.add_argument("--threads", type=int, help="torch threads (default: torch's choice)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = pick_device(args.device)
    with tempfile.TemporaryDirectory(prefix="iag-loader-bench.") as tmp:
        root, description = make_data(args, Path(tmp))
        dataset = PiadDataset(root, args.setting, "train", pairs_per_image=2, augment=True, val_fraction=0.0)
        loaders = {str(w): loader_rate(dataset, args.batch_size, w, args.batches) for w in args.num_workers}
        training = train_rate(dataset, args.batch_size, args.model, args.steps, device)
    report = {
        "dataset": description,
        "train_images": len(dataset),
        "device": str(device) if device.type == "cpu" else torch.cuda.get_device_name(device),
        "threads": torch.get_num_threads(),
        "batch_size": args.batch_size,
        "pairs_per_image": 2,
        "model": args.model,
        "loader": loaders,
        "train": training,
        # > 1: the loader with that many workers delivers images faster than training consumes them.
        "loader_over_train": {w: round(r["samples_per_s"] / training["samples_per_s"], 2) for w, r in loaders.items()},
    }
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
