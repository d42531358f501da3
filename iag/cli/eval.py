"""iag-eval: evaluate an IAG checkpoint on PIAD's test pairs; print and write the paper's tables.

    iag-eval --data PIAD --setting Seen --checkpoint IAG_Seen.pt --out results/seen.json \\
             [--save-predictions] [--corrupt KIND[:LEVEL] | --corrupt-suite pointcloud-c] \\
             [--batch-size B] [--device D] [--skip-bad]

Prints the overall table and the tables per affordance and per object
(metric rows AUC, aIOU, SIM, MAE; AUC and aIOU in percent). Writes
``RESULTS.json`` (figures, tables, per-sample metrics, the checkpoint and the
settings) and beside it ``*_overall.csv``, ``*_per_affordance.csv``,
``*_per_object.csv``, ``*_per_sample.csv`` and with ``--save-predictions``
``*_predictions.npz``. Bad input prints ``error: ...`` and exits 2.

``--corrupt`` takes PointCloud-C's kinds (scale, jitter, rotate,
dropout_global, dropout_local, add_global, add_local) with an integer level
0-4, or our own (rotate_so3, partial, jitter_relative, dropout) with a free
level. ``--corrupt-suite pointcloud-c`` runs all 35 PointCloud-C conditions
and the clean pairs in one pass over the images (PIAD-C) and writes
``RESULTS.json`` with ``*_robustness.csv`` and ``*_table.csv`` beside it.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from iag.cli import run_command


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="iag-eval", description="Evaluate IAG on PIAD's test pairs (the paper's protocol).")
    parser.add_argument("--data", type=Path, required=True, help="PIAD root (holding Seen/ and Unseen/) or a setting folder")
    parser.add_argument("--setting", required=True, choices=("Seen", "Unseen"), help="PIAD partition")
    parser.add_argument("--checkpoint", type=Path, required=True, help="IAG_Seen.pt / IAG_Unseen.pt or a checkpoint of iag-train")
    parser.add_argument("--out", type=Path, required=True, help="RESULTS.json; the CSVs (and predictions) go beside it")
    parser.add_argument("--save-predictions", action="store_true", help="also write the heatmaps with the pair paths (.npz)")
    corruption = parser.add_mutually_exclusive_group()
    corruption.add_argument("--corrupt", metavar="KIND[:LEVEL]",
                            help="corrupt each test cloud: a PointCloud-C kind (scale, jitter, rotate, dropout_global, "
                                 "dropout_local, add_global, add_local) with a level 0-4, or rotate_so3, partial, "
                                 "jitter_relative, dropout with a free level")
    corruption.add_argument("--corrupt-suite", metavar="SUITE", choices=("pointcloud-c",),
                            help="pointcloud-c: every PointCloud-C kind at levels 0-4 and the clean pairs (PIAD-C)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the corruption (default: 0)")
    parser.add_argument("--batch-size", type=int, default=8, help="pairs per forward pass (default: 8)")
    parser.add_argument("--num-workers", type=int, default=0, help="DataLoader worker processes (default: 0)")
    parser.add_argument("--device", default="auto", help="auto (CUDA when available), cpu, cuda or cuda:K (default: auto)")
    parser.add_argument("--skip-bad", action="store_true", help="warn about and leave out bad samples instead of stopping")
    parser.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``iag-eval``; returns the exit status (2 on bad input, 130 when interrupted)."""
    args = build_parser().parse_args(argv)

    def run():
        if args.corrupt_suite is not None:
            yield from run_suite()
            return
        from iag.evaluation.eval_command import run_evaluation

        run = run_evaluation(
            args.data, args.setting, args.checkpoint, args.out, save_predictions=args.save_predictions,
            corruption=args.corrupt, batch_size=args.batch_size, device=args.device, skip_bad=args.skip_bad,
            seed=args.seed, num_workers=args.num_workers, progress=args.progress,
        )
        name = args.setting if args.corrupt is None else f"{args.setting} ({args.corrupt})"
        yield run.result.tables(name)
        yield "\n" + run.result.top1_line()
        if run.skipped:
            yield f"\nskipped {run.skipped} bad sample(s)"
        yield ""
        for path in run.files.values():
            yield f"wrote {path}"

    def run_suite():
        if args.save_predictions:
            from iag.errors import InputError

            raise InputError("--save-predictions: not available with --corrupt-suite (it keeps figures, not heatmaps)")
        from iag.evaluation.corruption_suite import run_suite_evaluation

        run = run_suite_evaluation(
            args.data, args.setting, args.checkpoint, args.out, args.corrupt_suite, batch_size=args.batch_size,
            device=args.device, skip_bad=args.skip_bad, seed=args.seed, num_workers=args.num_workers,
            progress=args.progress,
        )
        yield f"{args.setting}, {run.result.tables()}"
        if run.skipped:
            yield f"\nskipped {run.skipped} bad sample(s)"
        yield f"\n{run.info['seconds']:.1f} s"
        for path in run.files.values():
            yield f"wrote {path}"

    return run_command(run, verbose=args.verbose, interrupted="interrupted (no results written)")


if __name__ == "__main__":
    sys.exit(main())
