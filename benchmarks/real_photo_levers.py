"""Two cheap levers on how the affordance is named, measured on real photos (docs/real_photos_levers.md).

(a) the photo's weight ``w`` in the gate's class reading (``object_logits + w * photo_logits``);
(b) a box-geometry cue, ``log p_box(a | c, boxes)`` from a per-class logistic regression over eleven
features of the subject box against the object box, trained on a SynthPIAD draw's Seen training boxes,
added with weight ``lam`` to the affordance head's logits inside each class of the gate.

Neither touches the heatmap. Fitted and judged on the real photos of ``--photos`` (benchmarks/real_photos.py's
protocol, grey control included); checked on a SynthPIAD test split's top-1. Prints one JSON object.

    python benchmarks/real_photo_levers.py --photos ../shared/real_dev --clouds ../shared/piad_samples \\
        --boxes-from data/synth_small_boxes20
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import real_photos  # noqa: E402

import iag  # noqa: E402
from iag.affordances import object_mask  # noqa: E402
from iag.constants import AFFORDANCE_INDEX, AFFORDANCES, OBJECTS  # noqa: E402
from iag.data import PiadDataset, collate  # noqa: E402
from iag.inference import Grounder  # noqa: E402
from iag.io import load_image, read_labelme_boxes  # noqa: E402
from iag.piad_files import parse_image_name  # noqa: E402

W_GRID = (0, 0.25, 0.5, 0.75, 1, 1.5, 2, 3, 4, 6, 8)
LAM_GRID = (0, 0.25, 0.5, 0.75, 1, 1.5, 2, 3, 4)
AFFORDS = np.stack([object_mask(name) for name in OBJECTS])  # [23, 17] bool
FEATURES = 11


def box_features(sub: np.ndarray, obj: np.ndarray) -> np.ndarray:
    """``[B, 11]`` of boxes ``[B, 4]`` (x1, y1, x2, y2), unchanged by stretching either axis: centre offsets over the
    object box's width / height, log width and height ratios, the four edge offsets, IoU, the shares each covers."""
    sub, obj = np.asarray(sub, np.float64), np.asarray(obj, np.float64)
    ow, oh = np.maximum(obj[:, 2] - obj[:, 0], 1e-6), np.maximum(obj[:, 3] - obj[:, 1], 1e-6)
    sw, sh = np.maximum(sub[:, 2] - sub[:, 0], 1e-6), np.maximum(sub[:, 3] - sub[:, 1], 1e-6)
    iw = np.clip(np.minimum(sub[:, 2], obj[:, 2]) - np.maximum(sub[:, 0], obj[:, 0]), 0, None)
    ih = np.clip(np.minimum(sub[:, 3], obj[:, 3]) - np.maximum(sub[:, 1], obj[:, 1]), 0, None)
    inter = iw * ih
    return np.stack([
        ((sub[:, 0] + sub[:, 2]) - (obj[:, 0] + obj[:, 2])) / (2 * ow), ((sub[:, 1] + sub[:, 3]) - (obj[:, 1] + obj[:, 3])) / (2 * oh),
        np.log(sw / ow), np.log(sh / oh),
        (sub[:, 0] - obj[:, 0]) / ow, (sub[:, 2] - obj[:, 2]) / ow, (sub[:, 1] - obj[:, 1]) / oh, (sub[:, 3] - obj[:, 3]) / oh,
        inter / (sw * sh + ow * oh - inter), inter / (ow * oh), inter / (sw * sh),
    ], axis=1)


class BoxCue:
    """``log p_box(a | c, boxes)`` ``[B, 23, 17]``: a logistic regression per class over its affordances (-inf elsewhere)."""

    def __init__(self, features: np.ndarray, classes: list[str], affordances: list[str], l2: float = 0.01):
        x = torch.from_numpy(features)
        self.mean, self.std = x.mean(0), x.std(0).clamp(min=1e-6)
        x = (x - self.mean) / self.std
        c = torch.tensor([OBJECTS.index(k) for k in classes])
        a = torch.tensor([AFFORDANCE_INDEX[k] for k in affordances])
        self.weight = torch.zeros(len(OBJECTS), len(AFFORDANCES), FEATURES, dtype=torch.float64, requires_grad=True)
        self.bias = torch.zeros(len(OBJECTS), len(AFFORDANCES), dtype=torch.float64, requires_grad=True)
        mask = torch.from_numpy(AFFORDS)
        optimiser = torch.optim.LBFGS([self.weight, self.bias], max_iter=500, line_search_fn="strong_wolfe")

        def closure():
            optimiser.zero_grad()
            logits = torch.einsum("nf,naf->na", x, self.weight[c]) + self.bias[c]
            logits = logits.masked_fill(~mask[c], -1e9)
            loss = torch.nn.functional.cross_entropy(logits, a) + l2 * (self.weight**2).sum() / len(OBJECTS)
            loss.backward()
            return loss

        optimiser.step(closure)
        self.weight, self.bias = self.weight.detach(), self.bias.detach()

    def log_prob(self, features: np.ndarray) -> np.ndarray:
        x = (torch.from_numpy(features) - self.mean) / self.std
        logits = torch.einsum("nf,caf->nca", x, self.weight) + self.bias
        logits = logits.masked_fill(~torch.from_numpy(AFFORDS)[None], -math.inf)
        return torch.log_softmax(logits, dim=2).numpy()


def gated(head_logp: np.ndarray, object_logits: np.ndarray, photo_logits: np.ndarray, box_logp: np.ndarray | None,
          w: float, lam: float) -> np.ndarray:
    """``[B, 17]`` the gate's affordance probabilities ``sum_c p(c) softmax_{A(c)}(head + lam * box)`` with
    ``p(c) = softmax(object_logits + w * photo_logits)``, as :meth:`iag.model.IAG.gate` computes them at ``lam = 0``."""
    cls = object_logits + w * photo_logits
    pc = np.exp(cls - cls.max(1, keepdims=True))
    pc /= pc.sum(1, keepdims=True)
    within = np.broadcast_to(head_logp[:, None, :], (len(head_logp), len(OBJECTS), len(AFFORDANCES))).copy()
    if box_logp is not None and lam:
        within = within + lam * np.where(AFFORDS[None], box_logp, 0.0)
    within = np.where(AFFORDS[None], within, -np.inf)
    within = np.exp(within - within.max(2, keepdims=True))
    within /= within.sum(2, keepdims=True)
    return (pc[:, :, None] * within).sum(1)


def real_inputs(grounder: Grounder, photos, clouds) -> tuple[list[dict], dict[str, np.ndarray]]:
    """The benchmark's records and, row for row, what the levers need: head log-probabilities, the cloud's and the
    photo's class logits, the boxes' features."""
    records = real_photos.ground_photos(grounder, photos, clouds)
    model = grounder.model
    rows = {"head": [], "object": [], "photo": [], "features": [], "probabilities": []}
    by_name = {p.path.name: p for p in photos}
    prepared_clouds = {}
    images = {}
    for record in records:
        photo = by_name[record["photo"]]
        if photo.path not in images:
            images[photo.path] = grounder.prepare_image(load_image(photo.path), read_labelme_boxes(photo.boxes))
        image = images[photo.path]
        shown = image if record["condition"] == "with_photo" else grounder.without_photo(image)
        file = next(f for f in clouds[photo.object_class] if f.label == record["cloud"])
        if file.path not in prepared_clouds:
            from iag.io import read_cloud_with_labels

            prepared_clouds[file.path] = grounder.prepare_cloud(read_cloud_with_labels(file.path).points)
        cloud = prepared_clouds[file.path]
        g = grounder.ground(shown, cloud)
        with torch.inference_mode():
            photo_logits = model.classify_photo(shown.tensor[None], shown.obj_box[None], torch.tensor([shown.aspect]))[0]
        rows["head"].append(np.log(np.clip(g.head_probabilities, 1e-30, None)))
        rows["object"].append(cloud.encoding.object_logits[0].float().numpy())
        rows["photo"].append(photo_logits.float().numpy())
        rows["features"].append(box_features(shown.sub_box[None].numpy(), shown.obj_box[None].numpy())[0])
        rows["probabilities"].append(g.probabilities)
    return records, {k: np.stack(v) for k, v in rows.items()}


def synth_inputs(model, root: Path, setting: str) -> tuple[list[tuple[str, str]], dict[str, np.ndarray]]:
    """A SynthPIAD test split's (class, affordance) per pair and the same rows as :func:`real_inputs`."""
    dataset = PiadDataset(root, setting, "test")
    loader = torch.utils.data.DataLoader(dataset, batch_size=8, collate_fn=collate)
    truth, rows = [], {"head": [], "object": [], "photo": [], "features": [], "logits": []}
    with torch.inference_mode():
        for batch in loader:
            b, p = batch["points"].shape[:2]
            points = batch["points"].reshape(b * p, *batch["points"].shape[2:])
            rep = lambda t: t.repeat_interleave(p, dim=0)  # noqa: E731
            out = model(rep(batch["img"]), points, rep(batch["sub_box"]), rep(batch["obj_box"]), rep(batch["image_aspect"]))
            rows["head"].append(torch.log_softmax(out.head_logits.float(), 1).numpy())
            rows["object"].append(out.object_logits.float().numpy())
            rows["photo"].append(out.photo_object_logits.float().numpy())
            rows["features"].append(box_features(rep(batch["sub_box"]).numpy(), rep(batch["obj_box"]).numpy()))
            rows["logits"].append(out.logits.float().numpy())
            truth.extend((batch["object_class"][i // p], batch["affordance_name"][i // p]) for i in range(b * p))
    return truth, {k: np.concatenate(v) for k, v in rows.items()}


def training_boxes(root: Path) -> tuple[np.ndarray, list[str], list[str]]:
    """The features, classes and affordances of the boxes of ``root/Seen/Box_Train.txt`` (training images only)."""
    listing = root / "Seen" / "Box_Train.txt"
    subs, objs, classes, affordances = [], [], [], []
    for line in listing.read_text().split():
        boxes = read_labelme_boxes(root / line)
        if boxes.subject is None:
            continue
        object_class, affordance = parse_image_name(line)
        subs.append(boxes.subject)
        objs.append(boxes.object)
        classes.append(object_class)
        affordances.append(affordance)
    return box_features(np.array(subs), np.array(objs)), classes, affordances


def pick(scores: dict, prefer) -> float:
    """The grid value with the highest score, ties broken by ``prefer`` (smaller is preferred)."""
    best = max(scores.values())
    return min((v for v, s in scores.items() if s == best), key=prefer)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--photos", type=Path, required=True)
    parser.add_argument("--clouds", type=Path, action="append", default=[])
    parser.add_argument("--boxes-from", type=Path, required=True, help="SynthPIAD draw whose Seen training boxes train the cue")
    parser.add_argument("--checkpoint", type=Path, default=real_photos.BUNDLED_MODEL)
    parser.add_argument("--synth-test", type=Path, default=real_photos.BUNDLED_SYNTHPIAD)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    grounder = Grounder(iag.load_model(args.checkpoint))
    photos = real_photos.find_photos(args.photos)
    clouds = real_photos.find_clouds(real_photos.BUNDLED_SYNTHPIAD, args.clouds)
    records, rows = real_inputs(grounder, photos, clouds)
    # The gate rebuilt here must be the model's: w = 1, lam = 0 gives the grounder's probabilities.
    check = gated(rows["head"], rows["object"], rows["photo"], None, 1.0, 0.0)
    assert np.allclose(check, rows["probabilities"], atol=1e-4), np.abs(check - rows["probabilities"]).max()

    features, classes, affordances = training_boxes(args.boxes_from)
    cue = BoxCue(features, classes, affordances)
    box_real = cue.log_prob(rows["features"])
    truth_s, synth = synth_inputs(grounder.model, args.synth_test, "Seen")
    box_synth = cue.log_prob(synth["features"])
    assert np.allclose(gated(synth["head"], synth["object"], synth["photo"], None, 1.0, 0.0),
                       np.exp(synth["logits"]), atol=1e-4)

    def real_score(w: float, lam: float) -> dict:
        probs = gated(rows["head"], rows["object"], rows["photo"], box_real, w, lam)
        scored = []
        for record, p in zip(records, probs):
            top1 = AFFORDANCES[int(np.argmax(p))]
            scored.append({**record, "top1": top1, "top1_right": top1 == record["affordance"]})
        s = real_photos.score(scored)["summary"]
        return {"top1": s["with_photo"]["top1_photos"], "groups": s["with_photo"]["top1_groups"], "grey": s["grey"]["top1_photos"],
                "gap": s["photo_over_grey_points"], "auc": s["with_photo"]["mean_auc"],
                "pairs_top1": s["with_photo"]["top1_pairs"]}

    def synth_top1(w: float, lam: float) -> float:
        probs = gated(synth["head"], synth["object"], synth["photo"], box_synth, w, lam)
        return 100.0 * float(np.mean([AFFORDANCES[int(k)] == a for k, (_, a) in zip(probs.argmax(1), truth_s)]))

    def cue_alone(logp: np.ndarray, pairs: list[tuple[str, str]]) -> float:
        return 100.0 * float(np.mean([AFFORDANCES[int(np.argmax(logp[i, OBJECTS.index(c)]))] == a for i, (c, a) in enumerate(pairs)]))

    real_pairs = [(r["object"], r["affordance"]) for r in records]
    with_photo = [i for i, r in enumerate(records) if r["condition"] == "with_photo"]
    # The cue alone, per photo (one row per photo: the boxes are the same on each of its clouds).
    first_rows = {}
    for i in with_photo:
        first_rows.setdefault(records[i]["photo"], i)
    cue_photos = [i for i in first_rows.values()]
    result = {
        "training_boxes": len(classes),
        "baseline": {**real_score(1.0, 0.0), "synth_seen_top1": synth_top1(1.0, 0.0)},
        "cue_alone": {"real_photos_right": cue_alone(box_real[cue_photos], [real_pairs[i] for i in cue_photos]),
                      "real_photos": len(cue_photos),
                      "real_right_names": {records[i]["photo"]: AFFORDANCES[int(np.argmax(box_real[i, OBJECTS.index(records[i]["object"])]))]
                                           for i in cue_photos},
                      "synth_seen_top1": cue_alone(box_synth, truth_s)},
    }
    grid_a = {w: real_score(w, 0.0) for w in W_GRID}
    w_a = pick({w: s["top1"] for w, s in grid_a.items()}, lambda w: (abs(math.log(w)) if w else math.inf, w))
    result["a"] = {"grid": {str(w): s for w, s in grid_a.items()}, "chosen": w_a, **grid_a[w_a], "synth_seen_top1": synth_top1(w_a, 0.0)}
    grid_b = {lam: real_score(1.0, lam) for lam in LAM_GRID}
    lam_b = pick({lam: s["top1"] for lam, s in grid_b.items()}, lambda lam: lam)
    result["b"] = {"grid": {str(k): s for k, s in grid_b.items()}, "chosen": lam_b, **grid_b[lam_b], "synth_seen_top1": synth_top1(1.0, lam_b)}
    grid_ab = {(w, lam): real_score(w, lam) for w in W_GRID for lam in LAM_GRID}
    w_ab, lam_ab = pick({k: s["top1"] for k, s in grid_ab.items()},
                        lambda k: (abs(math.log(k[0])) if k[0] else math.inf, k[0], k[1]))
    result["a_b"] = {"chosen": [w_ab, lam_ab], **grid_ab[(w_ab, lam_ab)], "synth_seen_top1": synth_top1(w_ab, lam_ab)}
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
