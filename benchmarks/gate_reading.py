"""How an object gate's two outputs are best read as one affordance, on clean clouds and corrupted ones.

A gated model (``IAGConfig.object_gate``) has, per pair, the affordance head's logits ``l [17]`` and the
gate's class log-probabilities ``o [23]`` (the object head's, plus the photo's with ``photo_object``).
Three readings of them name a top-1 affordance:

- ``mixture`` (what :meth:`iag.IAG.gate` returns): ``argmax_a sum_c p(c) softmax_{A(c)}(l)_a``;
- ``likeliest_class``: the gate's top class ``c*``, then ``argmax_{a in A(c*)} l_a``;
- ``joint``: the ``a`` of the largest single term ``p(c) softmax_{A(c)}(l)_a``.

On clean renders the object head names the class almost always and the three agree; a real cloud or a
partial scan is read less surely. So each test cloud is grounded clean and under each of PointCloud-C's
seven corruptions (one level, seeded per cloud; :mod:`iag.corrupt`), and the top-1 of each reading is
measured under each condition, with the gate's object top-1 beside it.

Prints one JSON object.

    python benchmarks/gate_reading.py --data data/synth_small_photo17 --checkpoint assets/demo_model.pt
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import iag  # noqa: E402
from classifier_halves import head_inputs  # noqa: E402
from iag.corrupt_pointcloud_c import POINTCLOUD_C  # noqa: E402
from iag.data import PiadDataset  # noqa: E402

READINGS = ("mixture", "likeliest_class", "joint")


def terms(logits: torch.Tensor, object_logits: torch.Tensor, affords: torch.Tensor) -> torch.Tensor:
    """``[K, 23, 17]`` the mixture's terms ``p(c) softmax_{A(c)}(logits)_a`` (0 where c does not afford a)."""
    within = torch.softmax(logits[:, None, :].masked_fill(~affords, float("-inf")), dim=2)
    return torch.softmax(object_logits, dim=1)[:, :, None] * within


def read(reading: str, logits: torch.Tensor, object_logits: torch.Tensor, affords: torch.Tensor) -> torch.Tensor:
    """The top-1 affordance index ``[K]`` of one reading."""
    t = terms(logits.double(), object_logits.double(), affords)
    if reading == "mixture":
        return t.sum(1).argmax(1)
    if reading == "likeliest_class":
        best = object_logits.argmax(1)
        return logits.masked_fill(~affords[best], float("-inf")).argmax(1)
    if reading == "joint":
        return t.flatten(1).argmax(1) % logits.shape[1]
    raise ValueError(f"reading: expected one of {READINGS}, got {reading!r}")


def measure(data: str, setting: str, checkpoint: str, level: int, seed: int) -> dict:
    model = iag.load_model(checkpoint).eval()
    if model.object_head is None:
        raise SystemExit(f"{checkpoint}: this model has no object gate (IAGConfig.object_gate)")
    affords = model.affords
    conditions = ["clean", *POINTCLOUD_C]
    result: dict[str, dict] = {}
    for name in tqdm(conditions, desc="conditions"):
        corruption = None if name == "clean" else (name, level)
        dataset = PiadDataset(data, setting, "test", augment=False, corruption=corruption, corruption_seed=seed)
        x, labels, cloud, photo, classes = head_inputs(model, dataset)
        with torch.inference_mode():
            logits = model.decoder.cls_head(x)
        objects = cloud + (0 if photo is None else photo)
        row = {reading: float((read(reading, logits, objects, affords) == labels).double().mean()) for reading in READINGS}
        row["object_top1"] = float((objects.argmax(1) == classes).double().mean())
        row["pairs"] = len(labels)
        result[name] = row
    corrupted = {reading: float(np.mean([result[name][reading] for name in POINTCLOUD_C])) for reading in (*READINGS, "object_top1")}
    return {"data": data, "setting": setting, "checkpoint": checkpoint, "level": level, "seed": seed,
            "conditions": result, "corrupted_mean": corrupted}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="a PIAD-format folder")
    parser.add_argument("--setting", default="Seen", choices=("Seen", "Unseen"))
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--level", type=int, default=2, help="PointCloud-C level (0-4)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the corruptions")
    args = parser.parse_args(argv)
    print(json.dumps(measure(args.data, args.setting, args.checkpoint, args.level, args.seed), indent=2))


if __name__ == "__main__":
    main()
