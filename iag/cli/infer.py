"""iag-infer: ground one image's interaction on one point cloud and write the heatmap.

    iag-infer --checkpoint IAG_Seen.pt --image Img_Test_Bag_lift_1.jpg \\
        --boxes Img_Test_Bag_lift_1.json --points Point_Test_Bag_1.txt \\
        --out bag.npz --out bag.ply

``--boxes`` is a LabelMe JSON (as in PIAD) or ``x1,y1,x2,y2[;x1,y1,x2,y2]``
(object, then optional subject) in the image's own pixels. ``--points`` is a
PIAD point file, a mesh or cloud trimesh reads (.ply .obj .off .stl .glb;
meshes are sampled), .npy/.npz or .xyz/.txt; ``--up z`` turns a z-up file
y-up first, ``(x, y, z) -> (x, z, -y)``. Each ``--out`` is a ``.npz``
(``heatmap [N]``, ``logits [17]``, ``probabilities [17]``, ``similarity
[64, 16]``, ``points [N, 3]`` as read, y-up, ``affordances [17]``) or a ``.ply``
of the points coloured from grey (190, 190, 190) at heatmap 0 to red
(255, 0, 0) at 1, with the heatmap as a vertex property. The network's top-3
affordances are printed (with an object gate, after the classes the object
head reads in the cloud), then one line beside them with the photo hidden (a
flat grey image of its size, the same boxes), so a user sees whether the photo
decided, and, when the object's class is known (``--object``,
or the class a PIAD point file names), that class's affordances ranked among
themselves. Bad input prints ``error: ...`` and exits 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from iag.cli import run_command

OUT_SUFFIXES = (".npz", ".ply")


def heatmap_colours(heatmap: np.ndarray) -> np.ndarray:
    """``[N, 3]`` uint8 colours: ``round((1 - h) * grey + h * red)`` for ``h`` clipped to [0, 1] (the paper's map)."""
    from iag.render.colours import colour_map

    return colour_map(heatmap, "paper")


def ply_bytes(points: np.ndarray, heatmap: np.ndarray) -> bytes:
    """A binary little-endian PLY of coloured points with a ``heatmap`` vertex property."""
    from iag.data.io.ply import point_ply_bytes

    comment = "IAG affordance heatmap: grey (190,190,190) = 0, red (255,0,0) = 1"
    properties = {"heatmap": (np.asarray(heatmap, dtype=np.float32), "float")}
    return point_ply_bytes(points, heatmap_colours(heatmap), properties, [comment])


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="iag-infer",
        description="Ground the interaction in an image on a 3D point cloud with IAG; write the per-point heatmap.",
    )
    weights = parser.add_mutually_exclusive_group(required=True)
    weights.add_argument("--checkpoint", type=Path, help="IAG checkpoint (the published IAG_Seen.pt / IAG_Unseen.pt or one of ours)")
    weights.add_argument(
        "--random-weights", action="store_true", help="use freshly initialised weights (smoke tests only: the heatmap is meaningless)"
    )
    parser.add_argument("--image", type=Path, required=True, help="the interaction image (JPEG, PNG, WebP, ...)")
    parser.add_argument(
        "--boxes", required=True, help="LabelMe JSON, or 'x1,y1,x2,y2[;x1,y1,x2,y2]' (object, then subject) in image pixels"
    )
    parser.add_argument("--points", type=Path, required=True, help="PIAD point file, .ply .obj .off .stl .glb, .npy/.npz, .xyz/.txt")
    parser.add_argument(
        "--out", type=Path, action="append", required=True, help="output .npz and/or .ply (repeat for both)"
    )
    parser.add_argument("--device", default="cpu", choices=("cpu", "cuda"), help="where the network runs (default: cpu)")
    parser.add_argument("--mesh-samples", type=int, default=2048, help="points sampled from a mesh's surface (default: 2048)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the mesh sampling (default: 0)")
    parser.add_argument(
        "--up", default="y", choices=("y", "z"),
        help="the cloud's up axis: y (PIAD, default) or z (pybullet, MuJoCo, ROS, Blender); z-up is turned y-up by (x, y, z) -> (x, z, -y)",
    )
    parser.add_argument("--top-k", type=int, default=3, help="affordances to print (default: 3)")
    parser.add_argument(
        "--object", metavar="CLASS",
        help="the object's PIAD class (e.g. Chair): also rank its affordances among themselves "
        "(default: the class a PIAD point file names; none for other files)",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress")
    return parser


def read_boxes(text: str):
    """A LabelMe JSON when ``text`` names a .json or an existing file, else a box string."""
    from iag.data.io import parse_box_string, read_labelme_boxes

    path = Path(text)
    if path.suffix.lower() == ".json" or path.is_file():
        return read_labelme_boxes(path)
    return parse_box_string(text)


def run(args: argparse.Namespace) -> list[str]:
    """Do the work; return the lines to print. Raises IagError on bad input."""
    # The library (and torch) load here, not at module import, so that --help
    # and argument errors answer at once.
    import torch

    import iag
    from iag.atomic import atomic_path, atomic_write_bytes
    from iag.errors import InputError
    from iag.evaluation.eval_files import check_writable_folder
    from iag.affordances import a_class, object_mask
    from iag.constants import OBJECT_AFFORDANCES
    from iag.inference import Grounder
    from iag.data.io import load_image, read_cloud_with_labels

    for out in args.out:
        if out.suffix.lower() not in OUT_SUFFIXES:
            raise InputError(f"--out {out}: expected a .npz or .ply file, got {out.suffix or 'no suffix'!r}")
        if out.is_dir():
            raise InputError(f"--out {out}: is a folder; give a file name ending in .npz or .ply")
        check_writable_folder(out.parent)  # before the work, not after it
    if args.device == "cuda" and not torch.cuda.is_available():
        raise InputError("--device cuda: no CUDA device is available here (use --device cpu)")
    if args.mesh_samples < 3:
        raise InputError(f"--mesh-samples: expected at least 3, got {args.mesh_samples}")
    if not 1 <= args.top_k <= len(iag.AFFORDANCES):
        raise InputError(f"--top-k: expected 1..{len(iag.AFFORDANCES)}, got {args.top_k}")
    if args.object is not None:
        try:
            object_mask(args.object)
        except InputError as exc:
            raise InputError(f"--object: {exc}") from None

    image = load_image(args.image)
    boxes = read_boxes(args.boxes)
    loaded = read_cloud_with_labels(args.points, mesh_samples=args.mesh_samples, seed=args.seed, up=args.up)
    points = loaded.points
    object_class = args.object or (loaded.object_class if loaded.object_class in OBJECT_AFFORDANCES else None)
    model = iag.load_model(None if args.random_weights else args.checkpoint, device=args.device)
    grounder = Grounder(model, args.device, top_k=args.top_k)
    prepared_image = grounder.prepare_image(image, boxes, name=f"--boxes {args.boxes}")
    cloud = grounder.prepare_cloud(points)
    result = grounder.ground(prepared_image, cloud)
    # The same boxes on a flat grey picture: what the cloud and the boxes give alone.
    hidden = grounder.ground(grounder.without_photo(prepared_image), cloud)

    lines = []
    for out in args.out:
        if out.suffix.lower() == ".npz":
            with atomic_path(out) as tmp, open(tmp, "wb") as handle:
                np.savez(
                    handle,
                    heatmap=result.heatmap,
                    logits=result.logits,
                    probabilities=result.probabilities,
                    similarity=result.similarity,
                    points=points,
                    affordances=np.array(iag.AFFORDANCES),
                )
        else:
            atomic_write_bytes(out, ply_bytes(points, result.heatmap))
        lines.append(f"wrote {out}")
    def listed(classes: tuple[tuple[str, float], ...]) -> str:
        return ", ".join(f"{name} {prob:.3f}" for name, prob in classes)

    if result.photo_classes:
        lines.append(f"object head (the cloud alone): {listed(result.cloud_classes)}")
        lines.append(f"the photo's object box (ImageNet classifier): {listed(result.photo_classes)}")
        lines.append(f"both together: {listed(result.object_classes)}; the affordances below are read among theirs")
    elif result.object_classes:
        lines.append(f"object head (the cloud alone): {listed(result.object_classes)}; the affordances below are read among theirs")
    width = max(len(name) for name, _ in result.top)
    lines.append(f"top {len(result.top)} affordances:")
    lines.extend(f"  {name:<{width}}  {prob:.3f}" for name, prob in result.top)
    verdict = "the photo changed the top-1" if hidden.top[0][0] != result.top[0][0] else "the same top-1 without the photo"
    lines.append(f"with the photo: {listed(result.top)} | photo hidden (grey, same boxes): {listed(hidden.top)} ({verdict})")
    if grounder.model.body_head is not None:
        if grounder.body_problem is not None:
            lines.append(f"the photo is read without the body: {grounder.body_problem}")
        elif result.body_top():
            lines.append(f"the body (pose and hands about the object box) says: {listed(result.body_top(k=3))}")
        else:
            lines.append("the body: no person or hand found in the photo (read without it)")
    if object_class is None and result.object_unsure:
        name, prob = result.object_classes[0]
        lines.append(f"the object gate is unsure what the object is ({name} {prob:.3f} at most), so is the top-1: "
                     "name its class with --object CLASS to rank its affordances among themselves")
    if object_class is not None:
        ranked = result.top_for(object_class)
        given = "--object" if args.object else "the point file"
        lines.append(f"among {a_class(object_class)}'s affordances ({given}; renormalised over them):")
        width = max(len(name) for name, _ in ranked)
        lines.extend(f"  {name:<{width}}  {prob:.3f}" for name, prob in ranked)
    if args.random_weights:
        lines.append("(random weights: these numbers mean nothing)")
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``iag-infer``; returns the exit status (2 on bad input)."""
    args = build_parser().parse_args(argv)
    return run_command(lambda: run(args), verbose=args.verbose)


if __name__ == "__main__":
    sys.exit(main())
