"""Build ``assets/``: a subset of a SynthPIAD dataset and the demo model, so that
``iag-explore`` with no arguments needs nothing else.

    python scripts/make_assets.py --data data/synth_small --run runs/compare/Seen_iag --out assets

The subset keeps PIAD's layout and lists: for each setting, ``--test-clouds``
test clouds per class with every test pair that uses them, and for training
``--train-images`` images per (class, affordance) with ``--train-clouds``
clouds per class. The model is the run's validation-selected ``best.pt``
without its optimizer state (the published format, ``'optimizer': {}``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import iag  # noqa: E402
from iag.atomic import atomic_directory, atomic_write_text  # noqa: E402
from iag.constants import UNSEEN_TEST_OBJECTS  # noqa: E402
from iag.data.piad_files import parse_image_name  # noqa: E402
from iag.errors import IagError  # noqa: E402
from iag.network.body_head import BodyHead  # noqa: E402
from iag.train.body import collect_body_examples, fit_body_head  # noqa: E402

from average_models import average as average_models  # noqa: E402 (scripts/average_models.py, beside this one)

AVERAGE_KEEPS = ("decoder.cls_head",)  # --average-with keeps the affordance head (the optional heads are kept anyway)
from iag.train.trunk_weights import load_imagenet_classifier  # noqa: E402


def _lines(path: Path) -> list[str]:
    return [line.strip() for line in path.read_text().splitlines() if line.strip()]


def _cloud_class(path: str) -> str:
    return Path(path).stem.split("_")[-2]


def subset_setting(
    src: Path, dst: Path, setting: str, test_clouds: int, train_images: int, train_clouds: int,
    *, test_classes: tuple[str, ...] | None = None, train_from: str | None = None,
) -> dict:
    """Copy a subset of ``src/setting`` into ``dst/setting``; lines stay relative to the root.

    ``test_classes`` limits the test pairs to those classes; ``train_from``
    takes the training lines from another setting already in ``dst``, less
    the classes this setting holds out of training.
    """
    lists = src / setting
    files: set[str] = set()
    out: dict[str, list[str]] = {}

    imgs, boxes, pts = (_lines(lists / f"{kind}_Test.txt") for kind in ("Img", "Box", "Point"))
    kept_clouds: dict[str, list[str]] = defaultdict(list)
    for cloud in dict.fromkeys(pts):  # first-seen order
        cls = _cloud_class(cloud)
        if test_classes is not None and cls not in test_classes:
            continue
        if len(kept_clouds[cls]) < test_clouds:
            kept_clouds[cls].append(cloud)
    keep = {c for cs in kept_clouds.values() for c in cs}
    rows = [(i, b, p) for i, b, p in zip(imgs, boxes, pts) if p in keep]
    out["Img_Test.txt"], out["Box_Test.txt"], out["Point_Test.txt"] = (list(col) for col in zip(*rows))

    if train_from is not None:
        held_out = set(UNSEEN_TEST_OBJECTS) if setting == "Unseen" else set()
        for kind in ("Img", "Box", "Point"):
            lines = _lines(dst / train_from / f"{kind}_Train.txt")
            keep_line = (lambda l: _cloud_class(l) not in held_out) if kind == "Point" else (
                lambda l: parse_image_name(l)[0] not in held_out)
            out[f"{kind}_Train.txt"] = [l for l in lines if keep_line(l)]
        train_rows = list(zip(out["Img_Train.txt"], out["Box_Train.txt"]))
    else:
        imgs, boxes = _lines(lists / "Img_Train.txt"), _lines(lists / "Box_Train.txt")
        per_group: dict[tuple[str, str], int] = defaultdict(int)
        train_rows = []
        for i, b in zip(imgs, boxes):
            group = parse_image_name(i)
            if per_group[group] < train_images:
                per_group[group] += 1
                train_rows.append((i, b))
        out["Img_Train.txt"], out["Box_Train.txt"] = (list(col) for col in zip(*train_rows))
        per_class: dict[str, int] = defaultdict(int)
        out["Point_Train.txt"] = []
        for cloud in _lines(lists / "Point_Train.txt"):
            if per_class[_cloud_class(cloud)] < train_clouds:
                per_class[_cloud_class(cloud)] += 1
                out["Point_Train.txt"].append(cloud)

    (dst / setting).mkdir(parents=True, exist_ok=True)
    for name, lines in out.items():
        (dst / setting / name).write_text("\n".join(lines) + "\n")
        files.update(lines)
    for rel in sorted(files):
        target = dst / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src / rel, target)
    return {"test_pairs": len(rows), "test_clouds": len(keep), "train_images": len(train_rows),
            "train_clouds": len(out["Point_Train.txt"])}


def main(argv: list[str] | None = None) -> int:
    """The command line; 0 when written, 2 (with the reason on stderr, nothing written) on bad input."""
    try:
        _main(argv)
    except IagError as exc:
        print(f"make_assets: error: {exc}", file=sys.stderr)
        return 2
    return 0


def _main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", help="a generated SynthPIAD root (not needed with --model-only)")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--run", help="an iag-train run folder (best.pt, train_config.json, log.jsonl, curves.png)")
    source.add_argument("--from-model", help="a saved model to start from instead (its training records in --out are kept)")
    parser.add_argument("--out", default="assets")
    parser.add_argument("--test-clouds", type=int, default=2)
    parser.add_argument("--unseen-test-clouds", type=int, default=2)
    parser.add_argument("--train-images", type=int, default=1)
    parser.add_argument("--train-clouds", type=int, default=1)
    parser.add_argument("--model-only", action="store_true",
                        help="replace only the demo model and its records; keep the bundled dataset as it is")
    parser.add_argument("--photo-object", action="store_true",
                        help="let the photo name the object's class too: load the trunk's ImageNet classifier from the "
                             "installed package and set photo_object (the model needs an object gate and an untouched trunk)")
    parser.add_argument("--body-head", nargs="+", metavar="SYNTHPIAD",
                        help="add a body cue: fit a body head on the training renders of these SynthPIAD roots "
                             "(needs mediapipe, the 'body' extra) and set body_cue (the model needs an object gate)")
    parser.add_argument("--body-hidden", type=int, default=64, help="the body head's hidden width")
    parser.add_argument("--body-decay", type=float, default=0.1, help="the body head's weight decay")
    parser.add_argument("--body-weight", type=float, default=0.5, help="the body head's weight against the affordance head's")
    parser.add_argument("--average-with", type=Path, metavar="CKPT",
                        help="average the model's network with this one's (a fine-tune of the same start; heads kept)")
    parser.add_argument("--average-weight", type=float, default=0.25, help="--average-with's share of the average")
    args = parser.parse_args(argv)
    if not args.model_only and not args.data:
        parser.error("--data is required unless --model-only")
    src, out = Path(args.data or "."), Path(args.out)
    run = Path(args.run) if args.run else None

    counts = {}
    if not args.model_only:
        _write_subset(src, out, args, counts)
    body = None
    if args.body_head:
        examples = collect_body_examples(args.body_head)
        head = fit_body_head(examples.features, examples.objects, examples.affordances, hidden=args.body_hidden,
                             weight_decay=args.body_decay)
        body = (head, args.body_weight)
        counts["body_head"] = {"from": args.body_head, "images": examples.images, "with_a_body": len(examples.features)}
    average = (args.average_with, args.average_weight) if args.average_with else None
    _write_model(run or Path(args.from_model), out, photo_object=args.photo_object, body=body, average=average)
    print(json.dumps({"subset": counts or "kept", "model": str(out / "demo_model.pt"), "from": args.run or args.from_model},
                     indent=2))


def _write_subset(src: Path, out: Path, args: argparse.Namespace, counts: dict) -> None:
    with atomic_directory(out / "synthpiad", overwrite=True) as tmp:
        counts["Seen"] = subset_setting(src, tmp, "Seen", args.test_clouds, args.train_images, args.train_clouds)
        # Unseen: its held-out classes' test pairs; training lines shared with Seen's subset.
        counts["Unseen"] = subset_setting(src, tmp, "Unseen", args.unseen_test_clouds, 0, 0,
                                          test_classes=UNSEEN_TEST_OBJECTS, train_from="Seen")
        synth_config = json.loads((src / "synth_config.json").read_text())
        synth_config["subset"] = {"of": str(src), "counts": counts, "made_by": "scripts/make_assets.py"}
        (tmp / "synth_config.json").write_text(json.dumps(synth_config, indent=2) + "\n")


def _write_model(run: Path, out: Path, *, photo_object: bool = False, body: tuple[BodyHead, float] | None = None,
                 average: tuple[Path, float] | None = None) -> None:
    """The model of ``run`` (a run folder, or a model file) to ``out/demo_model.pt``; a run's records beside it."""
    ckpt = run if run.is_file() else run / ("best.pt" if (run / "best.pt").exists() else "last.pt")
    model = iag.load_model(ckpt)
    if photo_object:
        model = _with_photo_object(model)
    if body is not None:
        model = _with_body_head(model, *body)
    if average is not None:
        # The network (not its affordance, object or body heads) averaged with a fine-tune of the same start.
        model = average_models(model, iag.load_model(average[0]), average[1], keep=AVERAGE_KEEPS)
    saved = iag.network.checkpoint.read_checkpoint(ckpt)
    iag.save_checkpoint(out / "demo_model.pt", model, epoch=int(saved.get("Epoch", 0)),
                        metrics=saved.get("metrics", {}), source=str(ckpt))
    if run.is_file():
        return
    shutil.copy2(run / "train_config.json", out / "demo_model_train_config.json")
    if (run / "curves.png").exists():
        shutil.copy2(run / "curves.png", out / "demo_model_curves.png")
    if (run / "log.jsonl").exists():
        epochs = [line for line in _lines(run / "log.jsonl") if json.loads(line).get("kind") == "epoch"]
        atomic_write_text(out / "demo_model_validation.jsonl", "\n".join(epochs) + "\n")


def _with_photo_object(model: iag.IAG) -> iag.IAG:
    """``model`` with ``photo_object`` on and its trunk's ImageNet classifier loaded (no other weight changes)."""
    photo = _with_config(model, photo_object=True)
    load_imagenet_classifier(photo)
    return photo.eval()


def _with_body_head(model: iag.IAG, head: BodyHead, weight: float) -> iag.IAG:
    """``model`` with ``body_cue`` on, ``head`` as its body head and ``weight`` as its body weight."""
    hidden = head.net[0].out_features
    changed = iag.IAG(dataclasses.replace(model.config, body_cue=True, body_weight=float(weight), body_hidden=hidden))
    missing, unexpected = changed.load_state_dict(model.state_dict(), strict=False)
    if unexpected or any(not key.startswith("body_head.") for key in missing):
        raise SystemExit(f"body head: the model's weights do not match (missing {missing}, unexpected {unexpected})")
    changed.body_head.load_state_dict(head.state_dict(), strict=True)
    return changed.eval()


def _with_config(model: iag.IAG, **changes) -> iag.IAG:
    """A model of ``model``'s config with ``changes``, holding its weights (every key matched)."""
    changed = iag.IAG(dataclasses.replace(model.config, **changes))
    changed.load_state_dict(model.state_dict(), strict=True)
    return changed.eval()


if __name__ == "__main__":
    sys.exit(main())
