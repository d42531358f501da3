"""iag-synth: generate SynthPIAD, a procedural dataset in PIAD's exact format.

    iag-synth --out data/synth_small --scale small --seed 0

Writes ``Seen/`` and ``Unseen/`` with PIAD's split lists, JPEG interaction
images, LabelMe boxes and 2048-point clouds with 17 soft label columns,
plus ``synth_config.json``. Scales: ``tiny`` (a few dozen images, for
tests), ``small`` (about 2,000), ``full`` (about PIAD's size). The folder is
built beside ``--out`` and renamed when complete; an existing non-empty
folder is refused unless ``--overwrite``. Bad input prints ``error: ...``
and exits 2.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from iag.cli import run_command
from iag.synth.dataset import SCALES, generate_dataset
from iag.synth.images import WHOLE_BODY_SHARE


# Options that change only photo-like images, and what they do to that share of them.
_EXTRAS = {
    "textured": "whose object wears the grain of a bundled photograph",
    "bodies": "whose subject, when it is hands and arms only, gets the rest of a person behind it",
    "clutter": "with one to three other objects standing beside the object",
    "lighting": "lit from a random side, harder or softer, instead of the fixed light",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="iag-synth", description="Generate SynthPIAD, a procedural dataset in PIAD's format.")
    parser.add_argument("--out", type=Path, required=True, help="dataset folder to create (must not exist or be empty)")
    parser.add_argument("--scale", default="tiny", help=f"one of {', '.join(SCALES)} (default: tiny)")
    parser.add_argument("--seed", type=int, default=0, help="random seed; the same seed gives identical files (default: 0)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing folder once the new one is complete")
    parser.add_argument("--workers", type=int, default=None, help="processes to use (default: up to 2)")
    parser.add_argument("--photo-like", type=float, default=0.0, metavar="SHARE",
                        help="share of images (0-1) rendered closer to photographs: skin tones, clothes, "
                             "photographic backgrounds (CC0 / public domain) (default: 0)")
    for name, what in _EXTRAS.items():
        parser.add_argument(f"--{name}", type=float, default=0.0, metavar="SHARE",
                            help=f"share of the photo-like images (0-1) {what} (default: 0)")
    parser.add_argument("--whole-body", type=float, default=None, metavar="SHARE",
                        help=f"share of the images given a person by --bodies (0-1) that frame the whole person "
                             f"(default: {WHOLE_BODY_SHARE})")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``iag-synth``; returns the exit status (2 on bad input, 130 when interrupted)."""
    args = build_parser().parse_args(argv)

    def run():
        started = time.monotonic()
        out = generate_dataset(args.out, scale=args.scale, seed=args.seed, overwrite=args.overwrite, photo_like=args.photo_like,
                               progress=not args.quiet, workers=args.workers, whole_body=args.whole_body,
                               **{name: getattr(args, name) for name in _EXTRAS})
        yield f"wrote {out} ({args.scale}, seed {args.seed}) in {time.monotonic() - started:.1f} s"

    return run_command(run, interrupted="interrupted (no dataset was written)")


if __name__ == "__main__":
    sys.exit(main())
