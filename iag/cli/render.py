"""iag-render: figures of IAG's heatmaps in the paper's style, without a browser or a display.

    iag-render pairs --data PIAD --setting Seen --checkpoint IAG_Seen.pt \\
        [--checkpoint Baseline.pt] [--indices 0,5,9 | --count 6] --out fig.png
    iag-render image-clouds --checkpoint CKPT --image IMG [--boxes BOXES] \\
        --clouds C1 C2 ... [--affordance A] [--up y|z] --out fig.png
    iag-render cloud-images --checkpoint CKPT --cloud C --images I1 I2 ... \\
        [--boxes B1 B2 ...] [--up y|z] --out fig.pdf
    iag-render page --data PIAD --setting Seen --checkpoint CKPT \\
        [--pairs N | --indices 0,5,9 | --image IMG --points CLOUD] --out page/

- ``pairs``: test pairs of a PIAD tree (line k of the test lists), as
  columns of image (subject box yellow, object box red) / ground truth /
  each checkpoint's prediction.
- ``image-clouds``: one image grounded on many clouds (the paper's Fig. 7):
  the image first, then each cloud's prediction (and its ground truth when
  the clouds are PIAD point files and the affordance is known).
- ``cloud-images``: one cloud grounded through many images (Fig. 8): each
  image above the cloud's prediction for it.
- ``page``: an interactive 3D page (a folder of static files, viewed with
  no Python) of one pair or a grid of test pairs: see :mod:`iag.cli.page`.

Boxes are LabelMe JSONs or ``x1,y1,x2,y2[;x1,y1,x2,y2]`` (object, then
subject) in image pixels; by default the JSON beside each image (or in the
``Box/`` folder of a PIAD tree, for an image under ``Img/``). Samples
are laid out ``--cols`` to a band (``--rows`` bands); ``--checkpoint`` may
repeat to compare models row by row. ``--up z`` turns z-up cloud files y-up
(``(x, y, z) -> (x, z, -y)``) before grounding. Output ``.png``, ``.pdf`` or ``.svg``,
written atomically. Bad input prints ``error: ...`` and exits 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from iag.cli import run_command
from iag.cli.inputs import check_device, default_boxes, pair_predictions, parse_indices, read_boxes, spread_indices


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="iag-render",
        description="Render IAG affordance heatmaps into paper-style figures (PNG, PDF, SVG), headless.",
    )
    modes = parser.add_subparsers(dest="mode", required=True, metavar="MODE")

    def common(sub: argparse.ArgumentParser) -> None:
        sub.add_argument(
            "--checkpoint", type=Path, action="append", required=True,
            help="IAG checkpoint (published or of iag-train); repeat to compare models, one row each",
        )
        sub.add_argument("--out", type=Path, required=True, help="the figure: .png, .pdf or .svg")
        sub.add_argument("--cols", type=int, help="samples per band (default: all in one band, or as --rows needs)")
        sub.add_argument("--rows", type=int, help="bands of samples (with --cols, they must hold every sample)")
        sub.add_argument("--cmap", default="paper", choices=("paper", "viridis"), help="grey-to-red (default) or viridis")
        sub.add_argument(
            "--view", default="20,-45", help="ELEV,AZIM in degrees, y up (default: 20,-45; write --view=-10,30 for a negative elevation)"
        )
        sub.add_argument("--panel-size", type=int, default=240, help="panel side in pixels (default: 240)")
        sub.add_argument("--dpi", type=int, default=100, help="pixels per inch of the figure (default: 100)")
        sub.add_argument("--no-colorbar", dest="colorbar", action="store_false", help="leave out the colour bar")
        sub.add_argument("--device", default="cpu", help="where the network runs: cpu, cuda or cuda:K (default: cpu)")
        sub.add_argument("-v", "--verbose", action="store_true", help="log progress")

    pairs = modes.add_parser("pairs", help="test pairs of a PIAD dataset: image / ground truth / prediction")
    pairs.add_argument("--data", type=Path, required=True, help="PIAD root (holding Seen/ and Unseen/) or a setting folder")
    pairs.add_argument("--setting", default="Seen", choices=("Seen", "Unseen"), help="PIAD partition (default: Seen)")
    which = pairs.add_mutually_exclusive_group()
    which.add_argument("--indices", help="comma-separated test pair indices, e.g. 0,5,9")
    which.add_argument("--count", type=int, help="this many pairs spread evenly over the test set (default: 6)")
    common(pairs)

    image_clouds = modes.add_parser("image-clouds", help="one image grounded on many clouds (Fig. 7)")
    image_clouds.add_argument("--image", type=Path, required=True, help="the interaction image")
    image_clouds.add_argument("--boxes", help="LabelMe JSON or box string (default: the image's .json beside it)")
    image_clouds.add_argument("--clouds", type=Path, nargs="+", required=True, help="cloud files (PIAD .txt, .ply, .npy, ...)")
    image_clouds.add_argument("--affordance", help="the affordance whose PIAD labels are the truth (default: from the image's name)")
    common(image_clouds)

    cloud_images = modes.add_parser("cloud-images", help="one cloud grounded through many images (Fig. 8)")
    cloud_images.add_argument("--cloud", type=Path, required=True, help="the cloud file")
    cloud_images.add_argument("--images", type=Path, nargs="+", required=True, help="interaction images")
    cloud_images.add_argument("--boxes", nargs="+", help="one LabelMe JSON or box string per image (default: each image's .json)")
    common(cloud_images)
    for reads_clouds in (image_clouds, cloud_images):
        reads_clouds.add_argument(
            "--up", default="y", choices=("y", "z"),
            help="the cloud files' up axis: y (PIAD, default) or z; z-up is turned y-up by (x, y, z) -> (x, z, -y)",
        )

    from iag.cli.page import add_page_parser

    add_page_parser(modes)
    return parser


# --------------------------------------------------------------------- helpers


def _models(paths: Sequence[Path], device):
    """``[(row title, model)]``; titles are the checkpoint names, numbered when they repeat."""
    import iag

    stems = [p.stem for p in paths]
    models = []
    for i, path in enumerate(paths):
        title = stems[i] if stems.count(stems[i]) == 1 else f"{stems[i]} ({i + 1})"
        models.append((title, iag.load_model(path, device=device)))
    return models


def _prediction_title(cell) -> str:
    text = f"{cell.affordance} {cell.probability:.2f}"
    if cell.sim is not None:
        text += f" | SIM {cell.sim:.2f}"
    return text


def _check_common(args: argparse.Namespace) -> dict[str, Any]:
    from iag.errors import InputError
    from iag.render import FIGURE_SUFFIXES, parse_view

    if args.out.suffix.lower() not in FIGURE_SUFFIXES:
        raise InputError(f"--out {args.out}: expected a {', '.join(FIGURE_SUFFIXES)} file, got {args.out.suffix or 'no suffix'!r}")
    if args.out.is_dir():
        raise InputError(f"--out {args.out}: is a folder, expected a file name")
    for flag, value in (("--cols", args.cols), ("--rows", args.rows)):
        if value is not None and value < 1:
            raise InputError(f"{flag}: expected a positive number, got {value}")
    if not 16 <= args.panel_size <= 4096:
        raise InputError(f"--panel-size: expected 16..4096 pixels, got {args.panel_size}")
    if not 10 <= args.dpi <= 1200:
        raise InputError(f"--dpi: expected 10..1200, got {args.dpi}")
    device = check_device(args.device)
    for path in args.checkpoint:
        if not path.is_file():
            raise InputError(f"--checkpoint {path}: no such file")
    return {"device": device, "view": parse_view(args.view)}


def _layout(args: argparse.Namespace, checked: dict[str, Any]) -> dict[str, Any]:
    return {
        "cols": args.cols, "rows": args.rows, "cmap": args.cmap, "view": checked["view"],
        "panel_size": args.panel_size, "dpi": args.dpi, "colorbar": args.colorbar,
    }


# --------------------------------------------------------------------- modes


def _pairs(args: argparse.Namespace, checked: dict[str, Any]):
    import numpy as np

    from iag.data.piad_dataset import PiadDataset
    from iag.data.collate import collate
    from iag.errors import InputError
    from iag.data.io import check_boxes, load_image, read_labelme_boxes
    from iag.evaluation.metrics import per_sample_metrics
    from iag.render import CloudPanel, ImagePanel, render_columns

    dataset = PiadDataset(args.data, args.setting, "test")
    if args.indices is not None:
        indices = parse_indices(args.indices, len(dataset))
    else:
        count = 6 if args.count is None else args.count
        if count < 1:
            raise InputError(f"--count: expected a positive number, got {count}")
        indices = spread_indices(count, len(dataset))
    items = [dataset[i] for i in indices]
    device = checked["device"]
    models = _models(args.checkpoint, device)
    predictions = pair_predictions(collate(items), [model for _, model in models], device)

    from iag.constants import AFFORDANCES

    columns, titles = [], []
    for j, item in enumerate(items):
        image = load_image(item["image_path"])
        boxes = check_boxes(read_labelme_boxes(item["box_path"]), image.size, item["box_path"])
        points = item["points"][0].numpy().T.copy()  # [2048, 3] PIAD-normalised, as the network saw it
        truth = item["labels"][0].numpy()
        panels = [ImagePanel(image, boxes, title=f"{item['object_class']} #{indices[j]}"), CloudPanel(points, truth)]
        for heatmaps, probabilities in predictions:
            top = int(np.argmax(probabilities[j]))
            sim = float(per_sample_metrics(heatmaps[j][None], truth[None])["SIM"][0])
            title = f"{AFFORDANCES[top]} {probabilities[j, top]:.2f} | SIM {sim:.2f}"
            panels.append(CloudPanel(points, heatmaps[j], title=title))
        columns.append(panels)
        titles.append(item["affordance_name"].capitalize())
    row_titles = ["Image", "GT", *(name for name, _ in models)]
    return render_columns(columns, row_titles=row_titles, column_titles=titles, **_layout(args, checked))


def _image_clouds(args: argparse.Namespace, checked: dict[str, Any]):
    from iag.data.io import load_image, read_cloud_with_labels
    from iag.render import CloudPanel, ImagePanel, render_columns
    from iag.evaluation.studies import one_image_many_clouds

    boxes = read_boxes(args.boxes) if args.boxes else read_boxes(default_boxes(args.image, "--boxes"))
    image = load_image(args.image)
    from iag.evaluation.studies import image_affordance, parse_affordance

    affordance = parse_affordance(args.affordance, "--affordance") or image_affordance(args.image)
    models = _models(args.checkpoint, checked["device"])
    clouds = [read_cloud_with_labels(path, up=args.up) for path in args.clouds]
    studies = [
        one_image_many_clouds(model, image, boxes, clouds, affordance=affordance,
                              names=[p.stem for p in args.clouds])
        for _, model in models
    ]
    has_truth = any(cell.ground_truth is not None for cell in studies[0])
    columns, titles = [], []
    for j, first in enumerate(studies[0]):
        panels = []
        if has_truth:
            panels.append(None if first.ground_truth is None else CloudPanel(first.points, first.ground_truth))
        panels += [CloudPanel(study[j].points, study[j].heatmap, title=_prediction_title(study[j])) for study in studies]
        columns.append(panels)
        titles.append(first.object_class or first.name)
    row_titles = (["GT"] if has_truth else []) + [name for name, _ in models]
    lead = [ImagePanel(image, boxes, title=(affordance or "").capitalize() or None)] + [None] * (len(row_titles) - 1)
    return render_columns(columns, row_titles=row_titles, column_titles=titles, lead=lead, lead_title="Image",
                          **_layout(args, checked))


def _cloud_images(args: argparse.Namespace, checked: dict[str, Any]):
    from iag.errors import InputError
    from iag.data.io import load_image, read_cloud_with_labels
    from iag.render import CloudPanel, ImagePanel, render_columns
    from iag.evaluation.studies import image_affordance, one_cloud_many_images

    if args.boxes is not None and len(args.boxes) != len(args.images):
        raise InputError(f"--boxes: {len(args.boxes)} given for {len(args.images)} images (one per image, in order)")
    pairs = []
    for i, path in enumerate(args.images):
        boxes = read_boxes(args.boxes[i]) if args.boxes else read_boxes(default_boxes(path, f"--boxes for {path}"))
        pairs.append((load_image(path), boxes))
    affordances = [image_affordance(p) for p in args.images]
    models = _models(args.checkpoint, checked["device"])
    names = [p.stem for p in args.images]
    cloud = read_cloud_with_labels(args.cloud, up=args.up)
    studies = [
        one_cloud_many_images(model, cloud, pairs, affordances=affordances, names=names) for _, model in models
    ]
    has_truth = any(cell.ground_truth is not None for cell in studies[0])
    columns, titles = [], []
    for j, first in enumerate(studies[0]):
        panels = [ImagePanel(*pairs[j])]
        if has_truth:
            panels.append(None if first.ground_truth is None else CloudPanel(first.points, first.ground_truth))
        panels += [CloudPanel(study[j].points, study[j].heatmap, title=_prediction_title(study[j])) for study in studies]
        columns.append(panels)
        titles.append((affordances[j] or first.name).capitalize())
    row_titles = ["Image"] + (["GT"] if has_truth else []) + [name for name, _ in models]
    return render_columns(columns, row_titles=row_titles, column_titles=titles, **_layout(args, checked))


def run(args: argparse.Namespace) -> list[str]:
    """Do the work; return the lines to print. Raises IagError on bad input."""
    from iag.render import save_figure

    if args.mode == "page":
        from iag.cli.page import run_page

        return run_page(args)
    checked = _check_common(args)
    build = {"pairs": _pairs, "image-clouds": _image_clouds, "cloud-images": _cloud_images}[args.mode]
    figure = build(args, checked)
    save_figure(figure, args.out)
    width, height = figure.canvas.get_width_height()
    return [f"wrote {args.out} ({width}x{height} px at {args.dpi} dpi)"]


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``iag-render``; returns the exit status (2 on bad input)."""
    args = build_parser().parse_args(argv)
    nothing = "no page written" if args.mode == "page" else "no figure written"
    return run_command(lambda: run(args), verbose=args.verbose, interrupted=f"interrupted ({nothing})")


if __name__ == "__main__":
    sys.exit(main())
