"""``iag-render page``: an interactive 3D page (static files, see :mod:`iag.render.share_page`) without a browser.

    iag-render page --data PIAD --setting Seen --checkpoint IAG_Seen.pt --pairs 24 --out page/
    iag-render page --data PIAD --checkpoint CKPT --indices 0,5,9 --out page/
    iag-render page --checkpoint CKPT --image IMG [--boxes BOXES] --points CLOUD --out page/

Test pairs are chosen as ``iag-render pairs`` chooses them (``--pairs N``:
N pairs spread evenly over the test set, as its ``--count``; ``--indices``:
line k of the test lists). One pair is laid out as the explorer's main view
(the image left of the cloud), several as a grid with each image left of its
cloud. ``--out`` must be a new or empty folder; it is checked before any work
and written atomically.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

__all__ = ["add_page_parser", "run_page"]


def add_page_parser(modes) -> argparse.ArgumentParser:
    """The ``page`` subcommand on ``iag-render``'s subparsers."""
    page = modes.add_parser(
        "page", help="an interactive 3D page of one pair or a grid of test pairs: static files, no Python to view"
    )
    page.add_argument("--checkpoint", type=Path, required=True, help="IAG checkpoint (published or of iag-train)")
    page.add_argument("--out", type=Path, required=True, help="the page's folder: new or empty")
    page.add_argument("--data", type=Path, help="PIAD root (holding Seen/ and Unseen/) or a setting folder")
    page.add_argument("--setting", default="Seen", choices=("Seen", "Unseen"), help="PIAD partition (default: Seen)")
    which = page.add_mutually_exclusive_group()
    which.add_argument("--pairs", type=int, help="this many test pairs (1..96) spread evenly over the test set (default: 1)")
    which.add_argument("--indices", help="comma-separated test pair indices, e.g. 0,5,9")
    page.add_argument("--image", type=Path, help="one pair of your own: the interaction image (with --points)")
    page.add_argument("--boxes", help="its LabelMe JSON or box string (default: the image's .json beside it)")
    page.add_argument("--points", type=Path, help="its cloud (PIAD .txt brings the ground truth, or .ply, .npy, ...)")
    page.add_argument("--up", default="y", choices=("y", "z"),
                      help="--points' up axis: y (PIAD, default) or z; z-up is turned y-up by (x, y, z) -> (x, z, -y)")
    page.add_argument("--affordance", help="with --image: the affordance of the truth (default: from the image's name)")
    page.add_argument("--cols", type=int, help="pairs per row of a grid (default: one row up to 4, else about 4:3)")
    page.add_argument("--cmap", default="paper", choices=("paper", "viridis"), help="grey-to-red (default) or viridis")
    page.add_argument(
        "--view", help="ELEV,AZIM of the starting camera in degrees, y up (default: 8,-15 for one pair, 0,0 for a grid)"
    )
    page.add_argument("--point-size", type=float, default=0.03, help="point size in scene units (default: 0.03)")
    page.add_argument("--device", default="cpu", help="where the network runs: cpu, cuda or cuda:K (default: cpu)")
    page.add_argument("-v", "--verbose", action="store_true", help="log progress")
    return page


def _check(args: argparse.Namespace) -> dict[str, Any]:
    """Everything that can be checked before any work (the output folder first)."""
    from iag.cli.inputs import check_device
    from iag.errors import InputError
    from iag.render import parse_view
    from iag.render.share_page import check_page_folder

    check_page_folder(args.out)
    own = args.image is not None or args.points is not None
    if own:
        if args.image is None or args.points is None:
            raise InputError("--image and --points: give both for a pair of your own")
        if args.data is not None or args.pairs is not None or args.indices is not None:
            raise InputError("--image/--points: a pair of your own goes without --data, --pairs and --indices")
        for flag, path in (("--image", args.image), ("--points", args.points)):
            if not path.is_file():
                raise InputError(f"{flag} {path}: no such file")
    elif args.data is None:
        raise InputError("--data: needed for test pairs (or give --image and --points)")
    elif args.boxes is not None or args.affordance is not None:
        raise InputError("--boxes and --affordance go with --image; test pairs bring their own")
    if args.pairs is not None and not 1 <= args.pairs <= 96:
        raise InputError(f"--pairs: expected 1..96, got {args.pairs}")
    if args.cols is not None and args.cols < 1:
        raise InputError(f"--cols: expected a positive number, got {args.cols}")
    if not 0.0 < args.point_size <= 1.0:
        raise InputError(f"--point-size: expected 0 < size <= 1, got {args.point_size}")
    if not args.checkpoint.is_file():
        raise InputError(f"--checkpoint {args.checkpoint}: no such file")
    device = check_device(args.device)
    return {"device": device, "view": None if args.view is None else parse_view(args.view), "own": own}


def _caption(affordance: str, probability: float, metrics) -> str:
    text = f"{affordance} {100 * probability:.0f}%"
    if metrics is not None:
        text += f" · SIM {metrics['SIM']:.2f}"
    return text


def _test_pairs(args: argparse.Namespace, checked: dict[str, Any]) -> list[dict[str, Any]]:
    """The chosen test pairs, grounded in one batch: image, boxes, normalised points, heatmap, truth, metrics."""
    import numpy as np

    import iag
    from iag.cli.inputs import pair_predictions, parse_indices, spread_indices
    from iag.constants import AFFORDANCES
    from iag.data.piad_dataset import PiadDataset
    from iag.data.collate import collate
    from iag.data.io import check_boxes, load_image, read_labelme_boxes
    from iag.evaluation.metrics import per_sample_metrics

    dataset = PiadDataset(args.data, args.setting, "test")
    if args.indices is not None:
        indices = parse_indices(args.indices, len(dataset))
    else:
        indices = spread_indices(1 if args.pairs is None else args.pairs, len(dataset))
    items = [dataset[i] for i in indices]
    model = iag.load_model(args.checkpoint, device=checked["device"])
    [(heatmaps, probabilities)] = pair_predictions(collate(items), [model], checked["device"])
    pairs = []
    for j, item in enumerate(items):
        image = load_image(item["image_path"])
        truth = item["labels"][0].numpy()
        top = int(np.argmax(probabilities[j]))
        pairs.append({
            "index": indices[j],
            "image": image,
            "image_name": Path(item["image_path"]).stem,
            "cloud_name": Path(item["cloud_paths"][0]).stem,
            "boxes": check_boxes(read_labelme_boxes(item["box_path"]), image.size, item["box_path"]),
            "points": item["points"][0].numpy().T.copy(),  # [2048, 3] PIAD-normalised, as the network saw it
            "heatmap": heatmaps[j],
            "truth": truth,
            "metrics": {k: float(v[0]) for k, v in per_sample_metrics(heatmaps[j][None], truth[None]).items()},
            "affordance": AFFORDANCES[top],
            "probability": float(probabilities[j, top]),
            "label": f"{item['object_class']} #{indices[j]} · {item['affordance_name']}",
        })
    return pairs


def _own_pair(args: argparse.Namespace, checked: dict[str, Any]) -> list[dict[str, Any]]:
    """The pair of ``--image``/``--points``, grounded on every point of the cloud."""
    import iag
    from iag.cli.inputs import default_boxes, read_boxes
    from iag.inference import Grounder
    from iag.data.io import load_image, read_cloud_with_labels
    from iag.data.piad_files import image_affordance
    from iag.evaluation.studies import one_image_many_clouds, parse_affordance

    boxes = read_boxes(args.boxes) if args.boxes else read_boxes(default_boxes(args.image, "--boxes"))
    image = load_image(args.image)
    affordance = parse_affordance(args.affordance, "--affordance") or image_affordance(args.image)
    loaded = read_cloud_with_labels(args.points, up=args.up)
    grounder = Grounder(iag.load_model(args.checkpoint, device=checked["device"]), checked["device"])
    prepared = grounder.prepare_cloud(loaded.points)
    [cell] = one_image_many_clouds(grounder, image, boxes, [prepared], labels=[loaded.labels], affordance=affordance,
                                   names=[args.points.stem])
    label = f"{loaded.object_class or args.points.stem}" + (f" · {affordance}" if affordance else "")
    return [{
        "index": None,
        "image": image,
        "image_name": args.image.stem,
        "cloud_name": args.points.stem,
        "boxes": boxes,
        "points": prepared.normalised,
        "heatmap": cell.heatmap,
        "truth": cell.ground_truth,
        "metrics": cell.metrics,
        "affordance": cell.affordance,
        "probability": cell.probability,
        "label": label,
    }]


def build_page(args: argparse.Namespace, checked: dict[str, Any]):
    """The :class:`~iag.render.share_page.SharePage` of the chosen pairs."""
    from iag.render.share_page import (
        GRID_VIEW,
        METRICS,
        PAIR_VIEW,
        PageCloud,
        PageImage,
        SharePage,
        grid_layout,
        metrics_line,
        pair_layout,
        thumbnail,
    )

    pairs = _own_pair(args, checked) if checked["own"] else _test_pairs(args, checked)
    model = args.checkpoint.stem
    if len(pairs) == 1:
        pair = pairs[0]
        layout = pair_layout()
        clouds = [PageCloud(pair["points"], layout.clouds[0], pair["heatmap"], pair["truth"], title=pair["cloud_name"],
                            caption=_caption(pair["affordance"], pair["probability"], pair["metrics"]),
                            name=f"{pair['image_name']} on {pair['cloud_name']}", metrics=pair["metrics"])]
        images = [PageImage(pair["image"], pair["boxes"], tuple(layout.images[0]), title=pair["image_name"])]
        title = f"{pair['image_name']} on {pair['cloud_name']} · model {model}"
        subtitle = metrics_line(pair["metrics"]) if pair["metrics"] is not None else "no ground truth for this cloud"
    else:
        layout = grid_layout(len(pairs), args.cols)
        clouds, images = [], []
        for pair, centre, image_centre in zip(pairs, layout.clouds, layout.images):
            clouds.append(PageCloud(pair["points"], centre, pair["heatmap"], pair["truth"], title=pair["label"],
                                    caption=_caption(pair["affordance"], pair["probability"], pair["metrics"]),
                                    name=f"{pair['image_name']} on {pair['cloud_name']}", metrics=pair["metrics"]))
            images.append(thumbnail(pair["image"], pair["boxes"], image_centre))
        title = f"{len(pairs)} {args.setting} test pairs of {args.data.name} · model {model}"
        known = [p["metrics"] for p in pairs if p["metrics"] is not None]
        subtitle = "mean over the pairs: " + metrics_line(
            {name: _nanmean([m[name] for m in known]) for name in METRICS}) if known else ""
    metadata = {"checkpoint": args.checkpoint.name,  # the name only: a page is published, local paths are not
                "setting": args.setting if not checked["own"] else None,
                "test_indices": [p["index"] for p in pairs] if not checked["own"] else None}
    view = checked["view"] or (PAIR_VIEW if len(pairs) == 1 else GRID_VIEW)
    return SharePage(title, clouds, images, subtitle=subtitle, cmap=args.cmap, view=view,
                     point_size=args.point_size, metadata=metadata)


def _nanmean(values) -> float:
    import numpy as np

    finite = [v for v in values if np.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def run_page(args: argparse.Namespace) -> list[str]:
    """Check, ground, write; the lines to print. Raises IagError on bad input."""
    from iag.render.share_page import write_page

    checked = _check(args)
    page = build_page(args, checked)
    size = write_page(page, args.out)
    return [
        f"wrote {args.out}/ ({len(page.clouds)} pair{'s' if len(page.clouds) > 1 else ''}, {size / 1e6:.2f} MB)",
        f"view it: python -m http.server --directory {args.out} 8000, then open http://127.0.0.1:8000/",
    ]
