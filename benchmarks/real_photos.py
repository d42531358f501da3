"""How a model reads real interaction photos: per-photo AUC and majority top-1, same-class groups, a grey control.

For any folder of photos named as PIAD names them (``Img_<Split>_<Object>_<affordance>_<k>.jpg``, or
.jpeg / .png, with its LabelMe ``.json`` beside it), every photo is paired with every cloud of its class:

- the bundled SynthPIAD test clouds (``--synthpiad``, default ``assets/synthpiad``): those of the Seen and
  the Unseen test lists, each distinct file once (the bundled Unseen test clouds are copies of Seen ones,
  so a class has 2 there), and
- the real PIAD point files ``Point_*_<Object>_<k>.txt`` of each ``--clouds DIR`` (any number).

Each pair grounds the photo's boxes on the cloud through :class:`iag.inference.Grounder` (the door
``iag-infer`` uses) and is scored on the cloud's column of the photo's affordance with
:func:`iag.evaluation.metrics.per_sample_metrics`, the metrics ``iag-eval`` reports; a pair's top-1 is right when the
network's most probable affordance of all 17 is the photo's, as ``iag-eval``'s top-1.

Per photo: its mean AUC over its clouds, and its majority top-1: 1 when the top-1 is right on more than
half of its clouds, 0 when on fewer than half, 0.5 on a tie (exactly half). Over the folder: the mean of
the per-photo AUCs, the share of photos right (the sum of their majority scores over the photo count), the
same share over the same-class groups (the photos of the classes that have photos of two or more
affordances in the folder: there the photo alone can tell them apart), and the same protocol with each
photo hidden (:meth:`~iag.inference.Grounder.without_photo`: a flat grey image of the photo's size, its
boxes kept), which shows what the cloud and the boxes give alone.

    python benchmarks/real_photos.py --photos ../shared/real_dev --clouds ../shared/piad_samples \\
        --checkpoint assets/demo_model.pt --out docs/real_photos_real_dev.json

Prints a table per photo and the summary; ``--out`` writes one JSON (atomically) with every pair.
Bad input (no PIAD photo names, a class with no cloud, a bad LabelMe file) is one ``error:`` line, exit 2.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from collections import Counter, defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import iag  # noqa: E402
from iag.atomic import atomic_write_text  # noqa: E402
from iag.constants import AFFORDANCE_INDEX, SETTINGS  # noqa: E402
from iag.errors import DatasetError, FileFormatError, OutputError  # noqa: E402
from iag.inference import Grounder, PreparedCloud  # noqa: E402
from iag.data.io import load_image, read_cloud_with_labels, read_labelme_boxes  # noqa: E402
from iag.evaluation.metrics import per_sample_metrics  # noqa: E402
from iag.data.piad_files import cloud_name_class, parse_image_name  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
BUNDLED_SYNTHPIAD = REPO / "assets" / "synthpiad"
BUNDLED_MODEL = REPO / "assets" / "demo_model.pt"
PHOTO_SUFFIXES = (".jpg", ".jpeg", ".png")
CONDITIONS = ("with_photo", "grey")  # the photo as given; the photo hidden (flat grey, same boxes)
TIE_RULE = "a photo right on exactly half of its clouds counts as half a photo right"


class Photo(NamedTuple):
    """One PIAD-named photo and its LabelMe boxes."""

    path: Path
    boxes: Path
    object_class: str
    affordance: str


class CloudFile(NamedTuple):
    """One point file of a class, and how the tables name it (``Seen/Point_Test_Bag_57.txt``, ``Point_Test_Bag_1.txt``)."""

    path: Path
    label: str
    source: str  # "synthpiad" or "real"


def find_photos(folder: Path) -> list[Photo]:
    """The PIAD-named photos of ``folder`` (``Img_*`` with an image suffix), sorted by name.

    Raises:
        DatasetError: the folder is missing or has no ``Img_*`` photo; a photo's name names no PIAD class
            and affordance (the file is named).
        FileFormatError: a photo has no LabelMe ``.json`` beside it.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(folder, "no such folder of photos")
    photos = []
    for path in sorted(folder.iterdir()):
        if not (path.is_file() and path.name.startswith("Img_") and path.suffix.lower() in PHOTO_SUFFIXES):
            continue
        object_class, affordance = parse_image_name(path)
        boxes = path.with_suffix(".json")
        if not boxes.is_file():
            raise FileFormatError(boxes, f"missing: the LabelMe boxes of {path.name} (a .json of the same name beside it)")
        photos.append(Photo(path, boxes, object_class, affordance))
    if not photos:
        raise DatasetError(folder, "no PIAD photo names here: expected Img_<Split>_<Object>_<affordance>_<k>.jpg "
                                   "(or .jpeg / .png) with its LabelMe .json beside it")
    return photos


def find_clouds(synthpiad: Path | None, folders: Sequence[Path]) -> dict[str, list[CloudFile]]:
    """``{class: clouds}``: the SynthPIAD test clouds of ``synthpiad`` (both settings' test lists, each distinct
    file once, by content) and the PIAD point files ``Point_*_<Object>_<k>.txt`` of each of ``folders``.

    Raises:
        DatasetError: a folder is missing; a SynthPIAD test list names a file that is not there.
    """
    clouds: dict[str, list[CloudFile]] = defaultdict(list)
    if synthpiad is not None:
        synthpiad = Path(synthpiad)
        if not synthpiad.is_dir():
            raise DatasetError(synthpiad, "no such folder, expected a SynthPIAD root (holding Seen/ and Unseen/)")
        seen_digests: set[str] = set()
        for setting in SETTINGS:
            listing = synthpiad / setting / "Point_Test.txt"
            if not listing.is_file():
                continue
            for line_no, line in enumerate(listing.read_text(encoding="utf-8").splitlines(), 1):
                if not line.strip():
                    continue
                path = synthpiad / line.strip()
                if not path.is_file():
                    raise DatasetError(listing, f"names {line.strip()}, which is not there", line=line_no)
                digest = hashlib.sha256(path.read_bytes()).hexdigest()
                object_class = cloud_name_class(path)
                if digest in seen_digests or object_class is None:
                    continue
                seen_digests.add(digest)
                clouds[object_class].append(CloudFile(path, f"{setting}/{path.name}", "synthpiad"))
    for folder in folders:
        folder = Path(folder)
        if not folder.is_dir():
            raise DatasetError(folder, "no such folder of point files (--clouds)")
        for path in sorted(folder.glob("Point_*.txt")):
            object_class = cloud_name_class(path)
            if object_class is not None:
                clouds[object_class].append(CloudFile(path, path.name, "real"))
    return dict(clouds)


def ground_photos(grounder: Grounder, photos: Sequence[Photo], clouds: Mapping[str, Sequence[CloudFile]]) -> list[dict[str, Any]]:
    """One record per (photo, cloud, condition): the pair's metrics on the photo's affordance column and its top-1.

    Raises:
        DatasetError: a photo's class has no cloud (the photo is named).
        FileFormatError: a LabelMe file or a point file cannot be read, or a point file has no labels.
        InputError: a photo's boxes do not fit it.
    """
    for photo in photos:
        if not clouds.get(photo.object_class):
            raise DatasetError(photo.path, f"no cloud of class {photo.object_class} to pair it with "
                                           "(give real point files with --clouds DIR, or a SynthPIAD root with its test clouds)")
    prepared: dict[Path, tuple[PreparedCloud, np.ndarray]] = {}

    def cloud(file: CloudFile) -> tuple[PreparedCloud, np.ndarray]:
        if file.path not in prepared:
            loaded = read_cloud_with_labels(file.path)
            if loaded.labels is None:
                raise FileFormatError(file.path, "has no affordance labels: expected a PIAD point file (x y z and 17 label columns)")
            prepared[file.path] = (grounder.prepare_cloud(loaded.points), loaded.labels)
        return prepared[file.path]

    records = []
    for photo in photos:
        image = grounder.prepare_image(load_image(photo.path), read_labelme_boxes(photo.boxes), name=str(photo.boxes))
        files = clouds[photo.object_class]
        pairs = [cloud(file) for file in files]
        for condition, shown in zip(CONDITIONS, (image, grounder.without_photo(image))):
            groundings = grounder.ground_many_clouds(shown, [p for p, _ in pairs])
            for file, (_, labels), result in zip(files, pairs, groundings):
                truth = labels[:, AFFORDANCE_INDEX[photo.affordance]]
                metrics = per_sample_metrics(result.heatmap[None], truth[None])
                in_object = result.top_for(photo.object_class)
                records.append({
                    "photo": photo.path.name, "object": photo.object_class, "affordance": photo.affordance,
                    "cloud": file.label, "cloud_source": file.source, "condition": condition,
                    **{name: float(values[0]) for name, values in metrics.items()},
                    "top1": result.top[0][0], "top1_right": result.top[0][0] == photo.affordance,
                    "top1_in_object": in_object[0][0],
                    "top3": [[name, round(float(p), 4)] for name, p in result.top],
                    # With an object gate: the class it reads from the cloud and the photo together (else []).
                    "object_classes": [[name, round(float(p), 4)] for name, p in result.object_classes],
                    "photo_classes": [[name, round(float(p), 4)] for name, p in result.photo_classes],
                })
    return records


def majority(right: Sequence[bool]) -> float:
    """A photo's majority top-1 over its clouds: 1 right on more than half, 0 on fewer, 0.5 on exactly half."""
    if not right:
        raise ValueError("majority: a photo with no clouds")
    k, n = sum(bool(r) for r in right), len(right)
    return 1.0 if 2 * k > n else 0.5 if 2 * k == n else 0.0


def score(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The protocol's figures from per-pair records (``photo``, ``object``, ``affordance``, ``condition``,
    ``AUC``, ``top1``, ``top1_right``): per photo, and over the photos, with the photo and hidden (grey).

    Percentages are in 0..100. A photo's AUC is the mean over its clouds where defined (a cloud with no point
    of the affordance has none); ``mean_auc`` is the mean of the photos' AUCs.
    """
    by_photo: dict[str, dict[str, list[Mapping[str, Any]]]] = defaultdict(lambda: defaultdict(list))
    for record in records:
        by_photo[record["photo"]][record["condition"]].append(record)
    per_photo = []
    for name in sorted(by_photo):
        first = next(iter(by_photo[name].values()))[0]
        entry: dict[str, Any] = {"photo": name, "object": first["object"], "affordance": first["affordance"]}
        for condition, pairs in sorted(by_photo[name].items()):
            aucs = [p["AUC"] for p in pairs if np.isfinite(p["AUC"])]
            votes = Counter(p["top1"] for p in pairs)
            entry[condition] = {
                "clouds": len(pairs), "right": sum(bool(p["top1_right"]) for p in pairs),
                "majority": majority([bool(p["top1_right"]) for p in pairs]),
                "auc": float(np.mean(aucs)) if aucs else float("nan"),
                # The most frequent top-1 over the clouds (the first met on a tie), for the table.
                "top1": votes.most_common(1)[0][0],
            }
        per_photo.append(entry)

    affordances_of: dict[str, set[str]] = defaultdict(set)
    for entry in per_photo:
        affordances_of[entry["object"]].add(entry["affordance"])
    group_classes = sorted(c for c, affs in affordances_of.items() if len(affs) >= 2)

    def share(entries: Sequence[Mapping[str, Any]], condition: str) -> float | None:
        scored = [e[condition]["majority"] for e in entries if condition in e]
        return 100.0 * sum(scored) / len(scored) if scored else None

    summary: dict[str, Any] = {"photos": len(per_photo), "pairs": sum(len(v.get(CONDITIONS[0], [])) for v in by_photo.values()),
                               "tie_rule": TIE_RULE, "group_classes": group_classes}
    for condition in CONDITIONS:
        entries = [e for e in per_photo if condition in e]
        if not entries:
            continue
        aucs = [e[condition]["auc"] for e in entries if np.isfinite(e[condition]["auc"])]
        in_groups = [e for e in entries if e["object"] in group_classes]
        summary[condition] = {
            "mean_auc": float(np.mean(aucs)) if aucs else float("nan"),
            "top1_photos": share(entries, condition),
            "top1_photos_right": sum(e[condition]["majority"] for e in entries),
            "top1_pairs": 100.0 * float(np.mean([r["top1_right"] for r in records if r["condition"] == condition])),
            "top1_groups": share(in_groups, condition),
            "groups": {c: share([e for e in in_groups if e["object"] == c], condition) for c in group_classes},
        }
    if all(condition in summary for condition in CONDITIONS):
        summary["photo_over_grey_points"] = summary["with_photo"]["top1_photos"] - summary["grey"]["top1_photos"]
    return {"per_photo": per_photo, "summary": summary}


def format_report(scored: Mapping[str, Any]) -> str:
    """The table per photo and the summary lines, as text."""
    rows = [("photo", "clouds", "AUC", "right", "maj", "top-1", "grey AUC", "grey right", "grey maj", "grey top-1")]
    for e in scored["per_photo"]:
        p, g = e["with_photo"], e.get("grey", {})
        rows.append((e["photo"], str(p["clouds"]), f"{p['auc']:.1f}", f"{p['right']}/{p['clouds']}", f"{p['majority']:g}",
                     p["top1"], f"{g['auc']:.1f}" if g else "", f"{g['right']}/{g['clouds']}" if g else "",
                     f"{g['majority']:g}" if g else "", g.get("top1", "")))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in rows]
    s = scored["summary"]
    lines.append("")
    lines.append(f"{s['photos']} photos, {s['pairs']} pairs; {s['tie_rule']}")
    for condition in CONDITIONS:
        if condition not in s:
            continue
        c = s[condition]
        groups = ", ".join(f"{k} {v:.0f}%" for k, v in c["groups"].items()) or "none"
        lines.append(f"{condition:>10}: mean AUC {c['mean_auc']:.1f}, top-1 {c['top1_photos']:.1f}% of photos "
                     f"({c['top1_photos_right']:g} of {s['photos']}; {c['top1_pairs']:.1f}% of pairs), same-class groups "
                     + (f"{c['top1_groups']:.1f}% ({groups})" if c["top1_groups"] is not None else "none"))
    if "photo_over_grey_points" in s:
        lines.append(f"the photo over the grey control: {s['photo_over_grey_points']:+.1f} points of top-1")
    return "\n".join(lines)


def measure(photos: Path, clouds: Sequence[Path] = (), synthpiad: Path | None = BUNDLED_SYNTHPIAD,
            checkpoint: Path | None = BUNDLED_MODEL, *, grounder: Grounder | None = None) -> dict[str, Any]:
    """The whole protocol on the photos of ``photos``: every pair and the scored figures (see the module).

    ``grounder`` replaces the model of ``checkpoint`` (tests pass a small one).
    """
    found = find_photos(photos)
    files = find_clouds(synthpiad, clouds)
    if grounder is None:
        grounder = Grounder(iag.load_model(checkpoint))
    records = ground_photos(grounder, found, files)
    scored = score(records)
    return {
        "photos": str(photos), "clouds": [str(c) for c in clouds], "synthpiad": None if synthpiad is None else str(synthpiad),
        "checkpoint": None if checkpoint is None else str(checkpoint),
        "checkpoint_sha256": hashlib.sha256(Path(checkpoint).read_bytes()).hexdigest() if checkpoint else None,
        "model_config": grounder.model.config.to_dict(),
        "clouds_per_class": {c: [f.label for f in v] for c, v in sorted(files.items())
                             if any(p.object_class == c for p in found)},
        **scored, "pairs": records,
    }


def _json_ready(value: Any) -> Any:
    """``value`` with NaN (an AUC with no positive point) as null, so the file is strict JSON."""
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, Mapping):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    return value


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--photos", type=Path, required=True, help="folder of PIAD-named photos with LabelMe .json beside each")
    parser.add_argument("--clouds", type=Path, action="append", default=[],
                        help="folder of real PIAD point files Point_*_<Object>_<k>.txt (repeatable)")
    parser.add_argument("--synthpiad", type=Path, default=BUNDLED_SYNTHPIAD,
                        help="SynthPIAD root whose test clouds are paired too (default: the bundled one)")
    parser.add_argument("--no-synthpiad", action="store_true", help="pair with the --clouds files only")
    parser.add_argument("--checkpoint", type=Path, default=BUNDLED_MODEL, help="default: the bundled model")
    parser.add_argument("--out", type=Path, help="write the whole result as one JSON file")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (default: torch's)")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)

    def run() -> list[str]:
        if args.out is not None and not args.out.parent.is_dir():
            raise OutputError(f"--out {args.out}: its folder {args.out.parent} does not exist")
        result = measure(args.photos, args.clouds, None if args.no_synthpiad else args.synthpiad, args.checkpoint)
        lines = [format_report(result)]
        if args.out is not None:
            atomic_write_text(args.out, json.dumps(_json_ready(result), indent=1) + "\n")
            lines.append(f"wrote {args.out}")
        return lines

    from iag.cli import run_command

    return run_command(run)


if __name__ == "__main__":
    sys.exit(main())
