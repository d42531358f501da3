"""Speed and memory of the IAG network on this machine, against torchvision's resnet18.

Prints one JSON object. Each figure is the median of several runs, next to
the same measurement of ``resnet18`` taken in the same run (called in turn
with IAG's, so that a drift of the machine's speed reaches both), and their ratio
(machines here are noisy; ratios travel, seconds do not). The training step
is also split into forward (with the losses), backward and the Adam step, each
beside resnet18's. Peak memory is the peak resident set of a fresh process
doing only that measurement; for the training step ``iag_peak_rss_mb`` is
taken after two IAG steps and before resnet18's first (``peak_rss_mb`` has
both).

The training step runs with iag-train's malloc setting (glibc's transparent
huge pages, ``iag.cli.allocator``) unless ``--plain-malloc``; resnet18's step
runs in the same process, so under the same setting, its steps interleaved
with IAG's (``--train-steps`` of each, at least 4, after two warm-up steps
each). Its ``ratio`` is IAG's best step over resnet18's best (a step is only
ever slowed by the machine, never sped up, so the best is the steadiest
figure); ``ratio_of_medians`` and every step's time are beside it. The split
into forward / backward / Adam is that of the best step; ``cpu_ratio`` is
the same ratio in the process's CPU seconds per step, which other processes
on a busy machine stretch less than wall time. ``--profile`` also
runs one more IAG step under ``torch.profiler`` and lists its heaviest
operators by their own CPU time (the full table on stderr).

    python benchmarks/speed.py [--repeats 5] [--train-steps 5] [--profile] [--config published|demo] [--threads T] [--plain-malloc]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch
import torchvision

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import iag  # noqa: E402
from iag.cli.allocator import allocator_environment  # noqa: E402
from iag.network.model import IAG, IAGConfig  # noqa: E402

from timing import paired_median_times  # noqa: E402 (benchmarks/timing.py, beside this script)

CONFIGS = {
    "published": IAGConfig(),
    "demo": IAGConfig(image_backbone="efficientnet_lite0", dim=128, point_width=0.25, group_scale=0.25),
}
PROFILE_ROWS = 15


def _inputs(batch: int, seed: int = 0) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    pts = torch.randn(batch, 3, 2048, generator=g)
    pts = pts / pts.norm(dim=1, keepdim=True).amax(dim=-1, keepdim=True)
    img = torch.randn(batch, 3, 224, 224, generator=g)
    obj = torch.tensor([[30.0, 40.0, 150.0, 200.0]]).repeat(batch, 1)
    sub = torch.tensor([[60.0, 10.0, 210.0, 220.0]]).repeat(batch, 1)
    return img, pts, sub, obj


def profile_step(step: Callable[[], object], rows: int = PROFILE_ROWS) -> list[dict[str, object]]:
    """The heaviest operators of one more call of ``step``, by their own CPU time (children excluded).

    The full table goes to stderr; the top ``rows`` come back for the JSON.
    """
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        step()
    averages = prof.key_averages()
    print(averages.table(sort_by="self_cpu_time_total", row_limit=rows), file=sys.stderr)
    total = sum(event.self_cpu_time_total for event in averages) or 1.0
    heaviest = sorted(averages, key=lambda event: event.self_cpu_time_total, reverse=True)[:rows]
    return [
        {"op": event.key, "self_cpu_s": round(event.self_cpu_time_total / 1e6, 3),
         "share": round(event.self_cpu_time_total / total, 3), "calls": event.count}
        for event in heaviest
    ]


def measure(task: str, config: str, repeats: int, train_steps: int = 5, profile: bool = False) -> dict[str, object]:
    """Time one task for IAG and for resnet18, in this process."""
    model = IAG(CONFIGS[config]).eval()
    ref = torchvision.models.resnet18(weights=None).eval()
    batch = 16 if task.endswith("16") else 1
    img, pts, sub, obj = _inputs(batch)
    target = torch.rand(batch, 2048)
    label = torch.randint(0, 17, (batch,))

    phases_report: dict[str, float] = {}
    # Forward tasks: IAG and resnet18 called in turn, so that a drift in the machine's speed hits both.
    if task.startswith("forward"):
        with torch.inference_mode():
            t_model, t_ref = paired_median_times(lambda: model(img, pts, sub, obj), lambda: ref(img),
                                                 repeats if batch > 1 else 3 * repeats)
    elif task == "reground1":
        with torch.inference_mode():
            enc = model.encode_points(pts)
            t_model, t_ref = paired_median_times(lambda: model(img, enc, sub, obj), lambda: ref(img), 3 * repeats)
    elif task == "train16":
        from iag.train.losses import iag_loss

        model.train()
        ref.train()
        opt = torch.optim.Adam(model.parameters(), lr=1e-4)
        opt_ref = torch.optim.Adam(ref.parameters(), lr=1e-4)

        def phases(forward_loss, optimizer, cpu_log: list[float]) -> Callable[[], tuple[float, float, float]]:
            def step() -> tuple[float, float, float]:
                optimizer.zero_grad(set_to_none=True)
                cpu0 = time.process_time()
                t0 = time.perf_counter()
                loss = forward_loss()
                t1 = time.perf_counter()
                loss.backward()
                t2 = time.perf_counter()
                optimizer.step()
                t3 = time.perf_counter()
                cpu_log.append(time.process_time() - cpu0)
                return t1 - t0, t2 - t1, t3 - t2
            return step

        iag_cpu: list[float] = []
        ref_cpu: list[float] = []
        iag_step = phases(lambda: iag_loss(model(img, pts, sub, obj), target, label).total, opt, iag_cpu)
        ref_step = phases(lambda: torch.nn.functional.cross_entropy(ref(img), label), opt_ref, ref_cpu)
        iag_step(), iag_step()  # warm-up; the second step runs as every later one (buffers handed on)
        # The IAG step's own peak, before resnet18 adds its own to this process's.
        iag_peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        ref_step(), ref_step()
        # Interleaved, so that a change in the machine's load hits both alike; the best of several of each,
        # since a step is only ever slowed (by the load, page faults, another process), never sped up.
        pairs = [(iag_step(), ref_step()) for _ in range(max(4, train_steps))]
        mine_all = sorted((pair[0] for pair in pairs), key=sum)
        theirs_all = sorted((pair[1] for pair in pairs), key=sum)
        mine, theirs = mine_all[0], theirs_all[0]
        t_model, t_ref = sum(mine), sum(theirs)
        iag_median, ref_median = statistics.median(map(sum, mine_all)), statistics.median(map(sum, theirs_all))
        # CPU seconds of the process per step (both threads, spin-waits included): less stretched by other
        # processes than wall time, a second view of the same ratio on a busy machine.
        iag_cpu_best, ref_cpu_best = min(iag_cpu[-len(pairs):]), min(ref_cpu[-len(pairs):])
        phases_report = {
            "steps": len(pairs),
            "iag_best_cpu_s": iag_cpu_best, "resnet18_best_cpu_s": ref_cpu_best, "cpu_ratio": iag_cpu_best / ref_cpu_best,
            "iag_median_s": iag_median, "resnet18_median_s": ref_median, "ratio_of_medians": iag_median / ref_median,
            "iag_all_s": [round(sum(m), 3) for m in mine_all], "resnet18_all_s": [round(sum(t), 3) for t in theirs_all],
            "iag_forward_s": mine[0], "iag_backward_s": mine[1], "iag_adam_s": mine[2],
            "resnet18_forward_s": theirs[0], "resnet18_backward_s": theirs[1], "resnet18_adam_s": theirs[2],
            "forward_ratio": mine[0] / theirs[0], "backward_ratio": mine[1] / theirs[1],
            "iag_peak_rss_mb": iag_peak_mb,
        }
        if profile:
            phases_report["profile_top"] = profile_step(iag_step)
    else:
        raise SystemExit(f"unknown task {task}")
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    phases_report["load_average_after"] = [round(load, 2) for load in os.getloadavg()]
    return {"iag_s": t_model, "resnet18_s": t_ref, "ratio": t_model / t_ref, "peak_rss_mb": peak_mb, **phases_report}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--config", choices=sorted(CONFIGS), default="published")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--tasks", default="forward1,forward16,reground1,train16")
    parser.add_argument("--plain-malloc", action="store_true",
                        help="time the training step without iag-train's glibc malloc setting (iag.cli.allocator)")
    parser.add_argument("--train-steps", type=int, default=5, help="interleaved training steps of each (at least 4)")
    parser.add_argument("--profile", action="store_true",
                        help="also profile one more IAG training step: its heaviest operators (table on stderr)")
    parser.add_argument("--one", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.one:
        print(json.dumps(measure(args.one, args.config, args.repeats, args.train_steps, args.profile)))
        return
    result: dict[str, object] = {
        "config": args.config,
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "iag_version": iag.__version__,
    }
    for task in args.tasks.split(","):
        cmd = [sys.executable, __file__, "--one", task, "--config", args.config, "--repeats", str(args.repeats),
               "--train-steps", str(args.train_steps), *(["--profile"] if args.profile else [])]
        if args.threads:
            cmd += ["--threads", str(args.threads)]
        env = dict(os.environ)
        if task == "train16" and not args.plain_malloc:
            # As iag-train runs (iag.cli.allocator); resnet18 is measured in the same process, alike.
            env = allocator_environment(os.environ) or env
        done = subprocess.run(cmd, check=True, stdout=subprocess.PIPE, stderr=None if args.profile else subprocess.PIPE,
                              text=True, env=env)
        out = done.stdout
        result[task] = json.loads(out.strip().splitlines()[-1])
        if task == "train16":
            result[task]["malloc"] = env.get("GLIBC_TUNABLES", "")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
