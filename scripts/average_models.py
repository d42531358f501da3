"""Average two models' weights: ``(1 - weight) * A + weight * B``, tensor by tensor, into a new checkpoint.

    python scripts/average_models.py A.pt B.pt --weight 0.25 [--keep PREFIX ...] --out AB.pt

A and B must share their network (two fine-tunes of one start, say): the same configuration, except that A may
have the optional heads B lacks (object gate, photo reading, body cue), which stay A's, as do the tensors under
each ``--keep`` prefix and the integer ones (BatchNorm's step counters). The result has A's configuration and is
written atomically in the published format.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import iag  # noqa: E402
from iag.errors import IagError, InputError  # noqa: E402


# A's optional heads, which B may lack: they and their settings stay A's.
HEAD_FIELDS = ("object_gate", "photo_object", "body_cue", "body_weight", "body_hidden")


def average(a: iag.IAG, b: iag.IAG, weight: float, keep: tuple[str, ...] = ()) -> iag.IAG:
    """``a`` holding ``(1 - weight) * a + weight * b`` of every floating-point tensor both have, but those under
    a ``keep`` prefix."""
    network = {f: getattr(b.config, f) for f in HEAD_FIELDS}
    if dataclasses.replace(a.config, **network) != b.config:
        raise InputError(f"the two models differ in configuration: {a.config} and {b.config}")
    if not 0 <= weight <= 1:
        raise InputError(f"--weight: expected a number in [0, 1], got {weight}")
    theirs = b.state_dict()
    a.load_state_dict({k: ((1 - weight) * v + weight * theirs[k])
                       if v.is_floating_point() and k in theirs and not k.startswith(keep) else v
                       for k, v in a.state_dict().items()})
    return a.eval()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", type=Path)
    parser.add_argument("b", type=Path)
    parser.add_argument("--weight", type=float, required=True, help="B's share, in [0, 1]")
    parser.add_argument("--keep", nargs="*", default=[], metavar="PREFIX", help="tensors kept as A's (state-dict key prefixes)")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    try:
        model = average(iag.load_model(args.a), iag.load_model(args.b), args.weight, tuple(args.keep))
        iag.save_checkpoint(args.out, model, epoch=0, source=f"{1 - args.weight:g} * {args.a} + {args.weight:g} * {args.b}")
    except IagError as exc:
        print(f"average_models: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
