"""Speed and memory of the IAG network on this machine, against torchvision's resnet18.

Prints one JSON object. Each figure is the median of several runs, next to
the same measurement of ``resnet18`` taken in the same run, and their ratio
(machines here are noisy; ratios travel, seconds do not). Peak memory is the
peak resident set of a fresh process doing only that measurement.

    python benchmarks/speed.py [--repeats 5] [--config published|demo] [--threads T]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
from pathlib import Path

import torch
import torchvision

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import iag  # noqa: E402
from iag.model import IAG, IAGConfig  # noqa: E402

from timing import median_time  # noqa: E402 (benchmarks/timing.py, beside this script)

CONFIGS = {
    "published": IAGConfig(),
    "demo": IAGConfig(image_backbone="mobilenet_v3_small", dim=128, point_width=0.25, group_scale=0.25),
}


def _inputs(batch: int, seed: int = 0) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    pts = torch.randn(batch, 3, 2048, generator=g)
    pts = pts / pts.norm(dim=1, keepdim=True).amax(dim=-1, keepdim=True)
    img = torch.randn(batch, 3, 224, 224, generator=g)
    obj = torch.tensor([[30.0, 40.0, 150.0, 200.0]]).repeat(batch, 1)
    sub = torch.tensor([[60.0, 10.0, 210.0, 220.0]]).repeat(batch, 1)
    return img, pts, sub, obj


def measure(task: str, config: str, repeats: int) -> dict[str, float]:
    """Time one task for IAG and for resnet18, in this process."""
    model = IAG(CONFIGS[config]).eval()
    ref = torchvision.models.resnet18(weights=None).eval()
    batch = 16 if task.endswith("16") else 1
    img, pts, sub, obj = _inputs(batch)
    target = torch.rand(batch, 2048)
    label = torch.randint(0, 17, (batch,))

    if task.startswith("forward"):
        with torch.inference_mode():
            t_model = median_time(lambda: model(img, pts, sub, obj), repeats)
            t_ref = median_time(lambda: ref(img), repeats)
    elif task == "reground1":
        with torch.inference_mode():
            enc = model.encode_points(pts)
            t_model = median_time(lambda: model(img, enc, sub, obj), repeats)
            t_ref = median_time(lambda: ref(img), repeats)
    elif task == "train16":
        from iag.losses import iag_loss

        model.train()
        ref.train()
        opt = torch.optim.Adam(model.parameters(), lr=1e-4)
        opt_ref = torch.optim.Adam(ref.parameters(), lr=1e-4)

        def step() -> None:
            opt.zero_grad(set_to_none=True)
            out = model(img, pts, sub, obj)
            iag_loss(out, target, label).total.backward()
            opt.step()

        def step_ref() -> None:
            opt_ref.zero_grad(set_to_none=True)
            torch.nn.functional.cross_entropy(ref(img), label).backward()
            opt_ref.step()

        t_model = median_time(step, max(2, repeats // 2))
        t_ref = median_time(step_ref, max(2, repeats // 2))
    else:
        raise SystemExit(f"unknown task {task}")
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"iag_s": t_model, "resnet18_s": t_ref, "ratio": t_model / t_ref, "peak_rss_mb": peak_mb}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--config", choices=sorted(CONFIGS), default="published")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--tasks", default="forward1,forward16,reground1,train16")
    parser.add_argument("--one", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.one:
        print(json.dumps(measure(args.one, args.config, args.repeats)))
        return
    result: dict[str, object] = {
        "config": args.config,
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "iag_version": iag.__version__,
    }
    for task in args.tasks.split(","):
        cmd = [sys.executable, __file__, "--one", task, "--config", args.config, "--repeats", str(args.repeats)]
        if args.threads:
            cmd += ["--threads", str(args.threads)]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        result[task] = json.loads(out.strip().splitlines()[-1])
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
