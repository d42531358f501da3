"""How a model does on real PIAD interaction photos: AUC, aIOU, SIM, MAE and top-1 per pair.

Takes a folder of PIAD files named as PIAD names them (``Img_Test_<Object>_<affordance>_<k>.jpg``
with its LabelMe ``.json`` beside it, ``Point_Test_<Object>_<k>.txt``), pairs every image with
every cloud of its class, and grounds the image's affordance column. A pair's top-1 is right when
the network's most probable affordance is the image's; ``top1_in_object`` is the most probable among
the affordances the cloud's class affords (the paper's table B.1), reported beside it, never instead
of it. Prints one JSON object.

    python benchmarks/real_photos.py --samples ../shared/piad_samples --checkpoint assets/demo_model.pt

This is a check, never a selection: nothing here feeds training or model choice.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import iag  # noqa: E402
from iag.constants import AFFORDANCE_INDEX, AFFORDANCES  # noqa: E402
from iag.data.piad_files import parse_image_name  # noqa: E402
from iag.inference import Grounder  # noqa: E402
from iag.data.io import load_image, read_cloud_with_labels, read_labelme_boxes  # noqa: E402
from iag.evaluation.metrics import per_sample_metrics, summarize  # noqa: E402


def measure(samples: Path, checkpoint: str | None) -> dict:
    grounder = Grounder(iag.load_model(checkpoint))
    clouds: dict[str, list[Path]] = defaultdict(list)
    for path in sorted(samples.glob("Point_*.txt")):
        clouds[path.stem.split("_")[-2]].append(path)
    pairs, preds, gts = [], [], []
    for image_path in sorted(p for p in samples.iterdir() if p.name.startswith("Img_") and p.suffix.lower() in (".jpg", ".jpeg", ".png")):
        object_class, affordance = parse_image_name(image_path)
        prepared = grounder.prepare_image(load_image(image_path), read_labelme_boxes(image_path.with_suffix(".json")))
        for cloud_path in clouds.get(object_class, []):
            loaded = read_cloud_with_labels(cloud_path)
            result = grounder.ground(prepared, grounder.prepare_cloud(loaded.points))
            truth = loaded.labels[:, AFFORDANCE_INDEX[affordance]]
            metrics = {k: float(v[0]) for k, v in per_sample_metrics(result.heatmap[None], truth[None]).items()}
            top1 = result.top[0][0]
            in_object = result.top_for(object_class)
            pairs.append({"image": image_path.name, "cloud": cloud_path.name, "affordance": affordance, **metrics,
                          "top1": top1, "top1_right": top1 == affordance,
                          "top1_in_object": in_object[0][0], "top1_in_object_right": in_object[0][0] == affordance,
                          "in_object": [[name, round(p, 3)] for name, p in in_object],
                          "top3": [[name, round(float(p), 3)] for name, p in result.top],
                          # With an object gate: the classes it reads (else []); with photo_object, the gate's
                          # reading of cloud and photo together, and each alone.
                          "object_head": [[name, round(float(p), 3)] for name, p in (result.cloud_classes or result.object_classes)],
                          "photo": [[name, round(float(p), 3)] for name, p in result.photo_classes],
                          "object_gate": [[name, round(float(p), 3)] for name, p in result.object_classes]})
            preds.append(result.heatmap)
            gts.append(truth)
    if not pairs:
        raise SystemExit(f"{samples}: no PIAD image with a cloud of its class")
    per_pair = {k: np.array([p[k] for p in pairs]) for k in ("AUC", "aIOU", "SIM", "MAE")}
    return {
        "samples": str(samples), "checkpoint": checkpoint, "pairs": pairs,
        "mean": summarize(per_pair), "top1_accuracy": float(np.mean([p["top1_right"] for p in pairs])),
        "top1_in_object_accuracy": float(np.mean([p["top1_in_object_right"] for p in pairs])),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=Path, required=True, help="folder of PIAD images, LabelMe boxes and point files")
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--threads", type=int, default=0)
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    print(json.dumps(measure(args.samples, args.checkpoint), indent=2))


if __name__ == "__main__":
    main()
