"""Speed of the studies and of iag-render on this machine, next to torchvision's resnet18.

Prints one JSON object:

- ``study12``: one image grounded on 12 clouds with :func:`iag.evaluation.studies.one_image_many_clouds`,
  for the demo-size model and the published architecture (fresh weights:
  speed does not depend on them). ``cold_s`` starts from raw clouds (each
  cloud's point branch included); ``warm_s`` reuses prepared clouds (the
  explorer keeps them), so only the batched grounding counts.
- ``render4x6``: ``iag-render pairs`` of 6 test pairs with two demo-size
  checkpoints (rows image / GT / model A / model B: a 4 x 6 grid), timed in
  this process (``in_process_s``) and as a fresh command (``command_s``,
  Python and torch start-up included).
- ``resnet18_b1_s``: resnet18's batch-1 forward, measured in the same run, as a
  yardstick (machines here are noisy and shared; ratios travel, seconds do not).

Each figure is the median of ``--repeats`` runs after a warm-up.

    python benchmarks/studies.py [--data PIAD_ROOT] [--repeats 3] [--threads T]

Without ``--data`` a SynthPIAD ``tiny`` dataset is generated into a temporary
folder first (not timed).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import torch
import torchvision

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import iag  # noqa: E402
from iag.network.checkpoint import save_checkpoint  # noqa: E402
from iag.data.piad_dataset import PiadDataset  # noqa: E402
from iag.inference import Grounder  # noqa: E402
from iag.data.io import load_image, read_labelme_boxes, read_piad_points  # noqa: E402
from iag.network.model import IAG, IAGConfig  # noqa: E402
from iag.evaluation.studies import one_image_many_clouds  # noqa: E402

from timing import median_time  # noqa: E402 (benchmarks/timing.py, beside this script)

DEMO = dict(image_backbone="mobilenet_v3_small", dim=128, point_width=0.25, group_scale=0.25)
CONFIGS = {"demo": IAGConfig(**DEMO), "published": IAGConfig()}


def _test_pairs(root: Path) -> tuple[list[Path], Path, Path]:
    """Cloud files of the Seen test split, and one test image with its boxes."""
    dataset = PiadDataset(root, "Seen", "test")
    item = dataset[0]
    clouds = sorted({Path(p) for i in range(len(dataset)) for p in dataset[i]["cloud_paths"]}, key=str)
    return clouds, Path(item["image_path"]), Path(item["box_path"])


def study12(root: Path, repeats: int) -> dict[str, dict[str, float]]:
    clouds, image_path, box_path = _test_pairs(root)
    points = [read_piad_points(p).points for p in clouds]
    points = (points * (12 // len(points) + 1))[:12]
    image, boxes = load_image(image_path), read_labelme_boxes(box_path)
    result = {}
    for name, config in CONFIGS.items():
        torch.manual_seed(0)
        grounder = Grounder(IAG(config).eval())
        prepared = [grounder.prepare_cloud(p) for p in points]
        ready_image = grounder.prepare_image(image, boxes)
        cold = median_time(lambda: one_image_many_clouds(grounder, image, boxes, points), repeats)
        warm = median_time(lambda: one_image_many_clouds(grounder, ready_image, None, prepared), repeats)
        result[name] = {"cold_s": cold, "warm_s": warm, "clouds": len(points)}
    return result


def render4x6(root: Path, repeats: int, workdir: Path) -> dict[str, float]:
    from iag.cli.render import main as render_main

    checkpoints = []
    for name, config in (("IAG", IAGConfig(**DEMO)), ("Baseline", IAGConfig.baseline(**DEMO))):
        torch.manual_seed(0)
        path = workdir / f"{name}.pt"
        save_checkpoint(path, IAG(config))
        checkpoints += ["--checkpoint", str(path)]
    out = workdir / "grid.png"
    argv = ["pairs", "--data", str(root), "--setting", "Seen", "--count", "6", *checkpoints, "--out", str(out)]

    def in_process() -> None:
        with contextlib.redirect_stdout(io.StringIO()):  # keep this script's output one JSON object
            code = render_main(argv)
        if code != 0:
            raise SystemExit("iag-render failed")

    in_process_s = median_time(in_process, repeats)
    command = [sys.executable, "-m", "iag.cli.render", *argv]
    env = dict(os.environ, OMP_NUM_THREADS=str(torch.get_num_threads()))  # the same threads as this process
    command_s = median_time(lambda: subprocess.run(command, check=True, capture_output=True, env=env), max(1, repeats // 2))
    from PIL import Image

    width, height = Image.open(out).size
    return {"in_process_s": in_process_s, "command_s": command_s, "png_px": [width, height]}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, help="a PIAD root with at least 6 Seen test pairs (default: generate SynthPIAD tiny)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    workdir = Path(tempfile.mkdtemp(prefix="iag-bench-studies-"))
    try:
        root = args.data
        if root is None:
            from iag.synth import generate_dataset

            root = generate_dataset(workdir / "synth", scale="tiny", progress=False)
        ref = torchvision.models.resnet18(weights=None).eval()
        img = torch.randn(1, 3, 224, 224, generator=torch.Generator().manual_seed(0))
        with torch.inference_mode():
            resnet = median_time(lambda: ref(img), max(5, args.repeats))
        result = {
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
            "iag_version": iag.__version__,
            "data": str(args.data) if args.data else "SynthPIAD tiny (generated)",
            "resnet18_b1_s": resnet,
            "study12": study12(root, args.repeats),
            "render4x6": render4x6(root, args.repeats, workdir),
        }
        result["study12_demo_warm_over_resnet18"] = result["study12"]["demo"]["warm_s"] / resnet
        print(json.dumps(result, indent=2))
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


if __name__ == "__main__":
    main()
