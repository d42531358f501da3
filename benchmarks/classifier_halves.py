"""Which half of the affordance head's input decides its top-1: the point half g_p or the image half g_i?

IAG's head reads ``concat(g_p, g_i)``: ``g_p`` is the mean of the point tokens of the fused features
(the heatmap reads it too), ``g_i`` the mean of the image tokens. This benchmark grounds a split's
pairs, keeps the head's input, and measures the test top-1 of

- the head itself; the head with ``g_i`` taken from another test pair (a seeded permutation), and
  with ``g_p`` so taken: how much the head relies on each half;
- linear probes (multinomial logistic regression, fitted on the training split's pairs) on ``g_p``
  alone, ``g_i`` alone and both: how much of the affordance each half carries;
- each test cloud paired with the image of a test pair of another class (a seeded partner): the share
  of those pairs whose top-1 is an affordance the cloud's class affords (``in_cloud_class_mismatched``).
  A head that reads the object from the cloud keeps it high when the image says something else.

With an object gate (``IAGConfig.object_gate``), the head's top-1s are read through the gate, whose
object logits come with the cloud (so they move with ``g_p`` when it is swapped, not with ``g_i``),
and ``object_top1`` is the share of test pairs whose class the gate names right. When the photo names
the class too (``IAGConfig.photo_object``), its reading moves with ``g_i``, and ``cloud_object_top1`` /
``photo_object_top1`` are each reading's share alone (``photo_object_log_prob``: the photo's mean
``log p(true class | photo)``).

Prints one JSON object.

    python benchmarks/classifier_halves.py --data data/synth_small_photo14 --checkpoint assets/demo_model.pt
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import iag  # noqa: E402
from iag.constants import AFFORDANCE_INDEX, AFFORDANCES, OBJECT_AFFORDANCES, OBJECT_INDEX  # noqa: E402
from iag.data.piad_dataset import PiadDataset  # noqa: E402
from iag.data.collate import collate  # noqa: E402


def head_inputs(model, dataset: PiadDataset, batch_size: int = 8) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None,
                                                                          torch.Tensor | None, torch.Tensor]:
    """The head's inputs ``[K, 2C]``, the true affordance ``[K]``, the object head's logits ``[K, 23]`` (None
    without an object gate), the photo's ``[K, 23]`` (None without photo_object) and the true object class
    index ``[K]`` of every pair of ``dataset``."""
    kept: list[torch.Tensor] = []
    objects: list[torch.Tensor] = []
    photos: list[torch.Tensor] = []
    hook = model.decoder.cls_head.register_forward_hook(lambda module, args, out: kept.append(args[0].detach().clone()))
    labels, classes = [], []
    try:
        with torch.inference_mode():
            for batch in tqdm(DataLoader(dataset, batch_size=batch_size, collate_fn=collate), desc=dataset.split, leave=False):
                b, p = batch["points"].shape[:2]
                out = model(batch["img"].repeat_interleave(p, dim=0), batch["points"].reshape(b * p, *batch["points"].shape[2:]),
                            batch["sub_box"].repeat_interleave(p, dim=0), batch["obj_box"].repeat_interleave(p, dim=0),
                            batch["image_aspect"].repeat_interleave(p, dim=0))
                if out.object_logits is not None:
                    objects.append(out.object_logits)
                if out.photo_object_logits is not None:
                    photos.append(out.photo_object_logits)
                labels += [AFFORDANCE_INDEX[name] for name in batch["affordance_name"] for _ in range(p)]
                classes += [OBJECT_INDEX[name] for name in batch["object_class"] for _ in range(p)]
    finally:
        hook.remove()
    return (torch.cat(kept), torch.tensor(labels), (torch.cat(objects) if objects else None),
            (torch.cat(photos) if photos else None), torch.tensor(classes))


def mismatched_in_class(model, dataset: PiadDataset, seed: int = 0) -> tuple[float, int]:
    """The share of (image of another class, test cloud) pairs whose top-1 the cloud's class affords, and their count."""
    items = [dataset[i] for i in range(len(dataset))]
    rng = np.random.default_rng(seed)
    inside = []
    with torch.inference_mode():
        for item in items:
            others = [o for o in items if o["object_class"] != item["object_class"]]
            if not others:
                continue
            other = others[int(rng.integers(len(others)))]
            logits = model(other["img"][None], item["points"][:1], other["sub_box"][None], other["obj_box"][None],
                           other["image_aspect"][None]).logits
            inside.append(AFFORDANCES[int(logits.argmax())] in OBJECT_AFFORDANCES[item["object_class"]])
    return (float(np.mean(inside)) if inside else float("nan")), len(inside)


def fit_probe(x: torch.Tensor, y: torch.Tensor, weight_decay: float = 1e-3) -> torch.nn.Linear:
    """Multinomial logistic regression on standardised ``x`` (the standardisation folded into the layer)."""
    mean, std = x.mean(0), x.std(0).clamp_min(1e-6)
    z = (x - mean) / std
    probe = torch.nn.Linear(x.shape[1], len(AFFORDANCES), dtype=x.dtype)
    optimizer = torch.optim.LBFGS(probe.parameters(), max_iter=500, line_search_fn="strong_wolfe")

    def closure():
        optimizer.zero_grad()
        loss = torch.nn.functional.cross_entropy(probe(z), y) + weight_decay * probe.weight.square().sum()
        loss.backward()
        return loss

    optimizer.step(closure)
    with torch.no_grad():
        probe.weight /= std
        probe.bias -= probe.weight @ mean
    return probe


def measure(data: str, setting: str, checkpoint: str | None, seed: int = 0) -> dict:
    model = iag.load_model(checkpoint).eval()
    train_x, train_y, _, _, _ = head_inputs(model, PiadDataset(data, setting, "train", augment=False, val_fraction=0.0))
    test_set = PiadDataset(data, setting, "test", augment=False)
    test_x, test_y, cloud_objects, photo_objects, test_classes = head_inputs(model, test_set)
    half = test_x.shape[1] // 2
    perm = torch.randperm(len(test_x), generator=torch.Generator().manual_seed(seed))

    def gate_objects(cloud_rows: torch.Tensor, photo_rows: torch.Tensor) -> torch.Tensor | None:
        if cloud_objects is None:
            return None
        return cloud_objects[cloud_rows] + (0 if photo_objects is None else photo_objects[photo_rows])

    own_rows = torch.arange(len(test_x))
    test_objects = gate_objects(own_rows, own_rows)

    def head(x: torch.Tensor, objects: torch.Tensor | None = test_objects) -> torch.Tensor:
        logits = model.decoder.cls_head(x)
        return logits if objects is None else model.gate(logits, objects)

    def object_top1(logits: torch.Tensor | None) -> float | None:
        return None if logits is None else float((logits.argmax(1) == test_classes).double().mean())

    def top1(logits: torch.Tensor) -> float:
        return float((logits.argmax(1) == test_y).double().mean())

    with torch.inference_mode():
        own = top1(head(test_x))
        swapped_image = top1(head(torch.cat([test_x[:, :half], test_x[perm, half:]], 1), gate_objects(own_rows, perm)))
        swapped_points = top1(head(torch.cat([test_x[perm, :half], test_x[:, half:]], 1), gate_objects(perm, own_rows)))
    in_class, mismatched = mismatched_in_class(model, test_set, seed)
    probes = {}
    for name, columns in (("g_p", slice(0, half)), ("g_i", slice(half, None)), ("both", slice(None))):
        probe = fit_probe(train_x[:, columns].double(), train_y)
        with torch.no_grad():
            probes[name] = top1(probe(test_x[:, columns].double()))
    return {
        "data": data, "setting": setting, "checkpoint": checkpoint, "train_pairs": len(train_x), "test_pairs": len(test_x),
        "head_top1": own, "head_top1_g_i_from_another_pair": swapped_image, "head_top1_g_p_from_another_pair": swapped_points,
        "probe_top1": probes, "mismatched_pairs": mismatched, "in_cloud_class_mismatched": in_class,
        "object_gate": test_objects is not None,
        "object_top1": object_top1(test_objects), "photo_object": photo_objects is not None,
        "cloud_object_top1": object_top1(cloud_objects), "photo_object_top1": object_top1(photo_objects),
        "photo_object_log_prob": (None if photo_objects is None
                                  else float(photo_objects.gather(1, test_classes[:, None]).double().mean())),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="a PIAD-format folder")
    parser.add_argument("--setting", default="Seen", choices=("Seen", "Unseen"))
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--seed", type=int, default=0, help="seed of the permutation that swaps a half")
    args = parser.parse_args(argv)
    print(json.dumps(measure(args.data, args.setting, args.checkpoint, args.seed), indent=2))


if __name__ == "__main__":
    main()
