"""benchmarks/real_photos.py: the real-photo protocol against a case worked by hand, its inputs' errors, and runs
on the shared real photos (skipped without ../shared)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

import iag
from iag.constants import AFFORDANCE_INDEX, AFFORDANCES, BODY_FEATURES
from iag.data.keypoints import body_feature
from iag.errors import DatasetError, FileFormatError
from iag.inference import Grounder
from iag.data.io import image_to_tensor, load_image, read_cloud_with_labels, read_labelme_boxes
from iag.evaluation.metrics import per_sample_metrics

from conftest import REPO
sys.path.insert(0, str(REPO / "benchmarks"))
import real_photos  # noqa: E402
from real_photos import find_clouds, find_photos, majority, measure, score  # noqa: E402

from conftest import REAL_DEV, SAMPLES  # noqa: E402
SYNTHPIAD = REPO / "assets" / "synthpiad"
BUNDLED = REPO / "assets" / "demo_model.pt"
needs_samples = pytest.mark.skipif(not SAMPLES.is_dir(), reason=f"the shared PIAD samples are absent ({SAMPLES})")
needs_real_dev = pytest.mark.skipif(not REAL_DEV.is_dir(), reason=f"the shared real validation photos are absent ({REAL_DEV})")
pytestmark = pytest.mark.usefixtures("one_thread")


def _record(photo, object_class, affordance, condition, top1, auc=90.0):
    return {"photo": photo, "object": object_class, "affordance": affordance, "condition": condition,
            "AUC": auc, "top1": top1, "top1_right": top1 == affordance}


# ---------------------------------------------------------------- the protocol by hand


def test_majority_counts_a_tie_as_half():
    assert majority([True, True, False]) == 1.0
    assert majority([True, False, False]) == 0.0
    assert majority([True, False]) == 0.5
    assert majority([True, True, False, False]) == 0.5
    assert majority([True]) == 1.0 and majority([False]) == 0.0
    with pytest.raises(ValueError):
        majority([])


def test_score_against_a_case_worked_by_hand():
    # Bag has photos of two affordances (a same-class group); Chair and Mug one each.
    r = _record
    records = [
        # Bag lift: right on 2 of 3 clouds -> 1; grey: right on 1 of 3 -> 0.
        r("bag_lift", "Bag", "lift", "with_photo", "lift", 80.0), r("bag_lift", "Bag", "lift", "with_photo", "lift", 90.0),
        r("bag_lift", "Bag", "lift", "with_photo", "sit", 100.0),
        r("bag_lift", "Bag", "lift", "grey", "grasp", 50.0), r("bag_lift", "Bag", "lift", "grey", "sit", 60.0),
        r("bag_lift", "Bag", "lift", "grey", "lift", 70.0),
        # Bag grasp: right on 1 of 2 -> a tie, 0.5; grey: 2 of 2 -> 1. One cloud has no AUC (no positive point).
        r("bag_grasp", "Bag", "grasp", "with_photo", "grasp", 70.0), r("bag_grasp", "Bag", "grasp", "with_photo", "lift", math.nan),
        r("bag_grasp", "Bag", "grasp", "grey", "grasp", 40.0), r("bag_grasp", "Bag", "grasp", "grey", "grasp", math.nan),
        # Chair sit: wrong on both, with the photo and grey.
        r("chair_sit", "Chair", "sit", "with_photo", "move", 60.0), r("chair_sit", "Chair", "sit", "with_photo", "move", 62.0),
        r("chair_sit", "Chair", "sit", "grey", "move", 30.0), r("chair_sit", "Chair", "sit", "grey", "lay", 32.0),
        # Mug grasp: one cloud, right with the photo, wrong grey.
        r("mug_grasp", "Mug", "grasp", "with_photo", "grasp", 99.0), r("mug_grasp", "Mug", "grasp", "grey", "contain", 20.0),
    ]
    scored = score(records)
    per_photo = {e["photo"]: e for e in scored["per_photo"]}
    assert [per_photo[name]["with_photo"]["majority"] for name in ("bag_lift", "bag_grasp", "chair_sit", "mug_grasp")] == [1, 0.5, 0, 1]
    assert [per_photo[name]["grey"]["majority"] for name in ("bag_lift", "bag_grasp", "chair_sit", "mug_grasp")] == [0, 1, 0, 0]
    assert per_photo["bag_lift"]["with_photo"]["auc"] == pytest.approx(90.0)
    assert per_photo["bag_grasp"]["with_photo"]["auc"] == pytest.approx(70.0)  # the undefined AUC left out
    assert per_photo["bag_lift"]["with_photo"]["top1"] == "lift" and per_photo["chair_sit"]["grey"]["top1"] == "move"
    assert per_photo["bag_lift"]["with_photo"]["right"] == 2 and per_photo["bag_lift"]["with_photo"]["clouds"] == 3

    s = scored["summary"]
    assert s["photos"] == 4 and s["pairs"] == 8 and s["group_classes"] == ["Bag"]
    photo, grey = s["with_photo"], s["grey"]
    assert photo["top1_photos"] == pytest.approx(100 * 2.5 / 4)
    assert photo["top1_photos_right"] == 2.5
    assert photo["top1_pairs"] == pytest.approx(100 * 4 / 8)  # 2 + 1 + 0 + 1 of 8
    assert photo["top1_groups"] == pytest.approx(100 * 1.5 / 2) and photo["groups"] == {"Bag": pytest.approx(75.0)}
    assert photo["mean_auc"] == pytest.approx((90 + 70 + 61 + 99) / 4)
    assert grey["top1_photos"] == pytest.approx(25.0)
    assert grey["top1_groups"] == pytest.approx(50.0)
    assert grey["mean_auc"] == pytest.approx((60 + 40 + 31 + 20) / 4)
    assert s["photo_over_grey_points"] == pytest.approx(62.5 - 25.0)
    text = real_photos.format_report(scored)
    assert "bag_grasp" in text and "62.5% of photos" in text and "+37.5 points" in text


def test_no_same_class_group_is_none():
    s = score([_record("a", "Mug", "grasp", "with_photo", "grasp"), _record("b", "Bag", "lift", "with_photo", "sit")])["summary"]
    assert s["group_classes"] == [] and s["with_photo"]["top1_groups"] is None and s["with_photo"]["top1_photos"] == 50.0


# ---------------------------------------------------------------- inputs


def _photo(folder: Path, name: str, size=(120, 90), boxes=((10, 10, 100, 80), (30, 20, 80, 70))) -> Path:
    """A PIAD-named photo of noise with its LabelMe boxes (subject, object)."""
    rng = np.random.default_rng(len(name))
    path = folder / name
    Image.fromarray(rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8)).save(path)
    shapes = [{"label": label, "points": [list(box[:2]), list(box[2:])], "shape_type": "rectangle"}
              for label, box in zip(("subject", "object"), boxes)]
    path.with_suffix(".json").write_text(json.dumps({"shapes": shapes, "imageWidth": size[0], "imageHeight": size[1]}))
    return path


def test_a_folder_without_piad_names_is_refused(tmp_path):
    (tmp_path / "holiday.jpg").write_bytes(b"")
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(DatasetError, match=r"no PIAD photo names here") as err:
        find_photos(tmp_path)
    assert str(tmp_path) in str(err.value)
    with pytest.raises(DatasetError, match="no such folder"):
        find_photos(tmp_path / "absent")


def test_a_bad_photo_name_or_missing_boxes_names_the_file(tmp_path):
    bad = tmp_path / "Img_Val_Spaceship_fly_1.jpg"
    bad.write_bytes(b"")
    with pytest.raises(DatasetError, match="unknown object class 'Spaceship'") as err:
        find_photos(tmp_path)
    assert bad.name in str(err.value)
    bad.unlink()
    (tmp_path / "Img_Val_Mug_grasp_1.jpg").write_bytes(b"")
    with pytest.raises(FileFormatError, match=r"Img_Val_Mug_grasp_1.json: missing"):
        find_photos(tmp_path)


def test_clouds_found_per_class_and_bundled_copies_once(tmp_path):
    clouds = find_clouds(SYNTHPIAD, [])
    # The bundled Unseen test clouds are copies of Seen ones: each class has its 2 distinct files.
    assert {c: len(v) for c, v in clouds.items()} == {c: 2 for c in clouds} and len(clouds) == len(iag.OBJECTS)
    assert [f.label for f in clouds["Vase"]] == ["Seen/Point_Test_Vase_1.txt", "Seen/Point_Test_Vase_2.txt"]
    (tmp_path / "Point_Test_Mug_3.txt").write_text("")
    (tmp_path / "readme.txt").write_text("")
    mine = find_clouds(None, [tmp_path])
    assert list(mine) == ["Mug"] and mine["Mug"][0].source == "real"
    with pytest.raises(DatasetError, match="no such folder of point files"):
        find_clouds(None, [tmp_path / "absent"])


@pytest.fixture(scope="module")
def small_grounder() -> Grounder:
    """A small gated model with fresh weights: the protocol's wiring, not its figures."""
    torch.manual_seed(0)
    config = iag.IAGConfig(image_backbone="mobilenet_v3_small", dim=64, point_width=0.125, group_scale=0.25, object_gate=True)
    return Grounder(iag.IAG(config))


def test_a_class_without_clouds_and_a_bad_labelme_file_are_named(tmp_path, small_grounder):
    photo = _photo(tmp_path, "Img_Val_Knife_cut_1.jpg")
    with pytest.raises(DatasetError, match="no cloud of class Knife") as err:
        measure(tmp_path, [], None, None, grounder=small_grounder)
    assert photo.name in str(err.value)
    photo.with_suffix(".json").write_text("{not json")
    with pytest.raises(FileFormatError, match="is not valid JSON") as err:
        measure(tmp_path, [], SYNTHPIAD, None, grounder=small_grounder)
    assert "Img_Val_Knife_cut_1.json" in str(err.value)
    _photo(tmp_path, "Img_Val_Knife_cut_1.jpg", boxes=((10, 10, 100, 80), (30, 20, 300, 70)))  # object box off the photo
    with pytest.raises(iag.InputError, match="Img_Val_Knife_cut_1.json"):
        measure(tmp_path, [], SYNTHPIAD, None, grounder=small_grounder)


def test_pairs_and_grey_control_against_the_grounder_by_hand(tmp_path, small_grounder):
    photos = tmp_path / "photos"
    photos.mkdir()
    _photo(photos, "Img_Val_Knife_cut_1.jpg")
    _photo(photos, "Img_Val_Knife_stab_1.jpg", size=(90, 140), boxes=((5, 5, 80, 130), (20, 40, 70, 120)))
    _photo(photos, "Img_Val_Mug_grasp_2.png")
    result = measure(photos, [], SYNTHPIAD, None, grounder=small_grounder)
    assert result["clouds_per_class"] == {"Knife": ["Seen/Point_Test_Knife_85.txt", "Seen/Point_Test_Knife_86.txt"],
                                          "Mug": ["Seen/Point_Test_Mug_45.txt", "Seen/Point_Test_Mug_46.txt"]}
    assert len(result["pairs"]) == 3 * 2 * 2 and result["summary"]["group_classes"] == ["Knife"]
    # Each record by hand: the photo (or a flat grey image of its size with its boxes) on the cloud.
    g = small_grounder
    clouds = {}
    for record in result["pairs"]:
        path = photos / record["photo"]
        image = load_image(path)
        prepared = g.prepare_image(image, read_labelme_boxes(path.with_suffix(".json")))
        if record["condition"] == "grey":
            grey = Image.new("RGB", image.size, (128, 128, 128))
            prepared = g.prepare_tensor(image_to_tensor(grey), image.size, prepared.boxes)
        setting, name = record["cloud"].split("/")
        if name not in clouds:
            loaded = read_cloud_with_labels(SYNTHPIAD / setting / "Point" / "Test" / record["object"] / name)
            clouds[name] = (loaded, g.prepare_cloud(loaded.points))
        loaded, cloud = clouds[name]
        grounding = g.ground(prepared, cloud)
        truth = loaded.labels[:, AFFORDANCE_INDEX[record["affordance"]]]
        auc = per_sample_metrics(grounding.heatmap[None], truth[None])["AUC"][0]
        assert record["top1"] == AFFORDANCES[int(np.argmax(grounding.probabilities))]
        assert record["AUC"] == pytest.approx(float(auc), abs=1e-4, nan_ok=True)
    # And the summary is the photos' majorities of those records.
    right = {}
    for record in result["pairs"]:
        right.setdefault((record["photo"], record["condition"]), []).append(record["top1_right"])
    for condition in ("with_photo", "grey"):
        expected = np.mean([majority(v) for (_, c), v in right.items() if c == condition]) * 100
        assert result["summary"][condition]["top1_photos"] == pytest.approx(expected)


def test_command_writes_one_json_and_refuses_bad_input(tmp_path, capsys, monkeypatch, small_grounder):
    photos = tmp_path / "photos"
    photos.mkdir()
    _photo(photos, "Img_Val_Mug_grasp_1.jpg")
    monkeypatch.setattr(real_photos.iag, "load_model", lambda path: small_grounder.model)
    out = tmp_path / "result.json"
    assert real_photos.main(["--photos", str(photos), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "Img_Val_Mug_grasp_1.jpg" in printed and f"wrote {out}" in printed
    written = json.loads(out.read_text())
    assert written["summary"]["photos"] == 1 and len(written["pairs"]) == 4
    assert sorted(p.name for p in tmp_path.iterdir()) == ["photos", "result.json"]  # no temporary file left
    assert real_photos.main(["--photos", str(tmp_path)]) == 2
    assert "no PIAD photo names here" in capsys.readouterr().err
    assert real_photos.main(["--photos", str(photos), "--out", str(tmp_path / "absent" / "r.json")]) == 2
    assert "does not exist" in capsys.readouterr().err


# ---------------------------------------------------------------- the shared real photos, the bundled model


@pytest.fixture(scope="module")
def bundled() -> Grounder:
    return Grounder(iag.load_model(BUNDLED))


@needs_samples
def test_shared_pairs_scored_as_the_network_scores_them(bundled):
    result = measure(SAMPLES, [SAMPLES], SYNTHPIAD, BUNDLED, grounder=bundled)
    assert result["clouds_per_class"] == {
        "Bag": ["Seen/Point_Test_Bag_57.txt", "Seen/Point_Test_Bag_58.txt", "Point_Test_Bag_1.txt"],
        "Chair": ["Seen/Point_Test_Chair_61.txt", "Seen/Point_Test_Chair_62.txt", "Point_Test_Chair_1.txt"]}
    # The real Chair pair through the model's own forward (as iag-eval runs it), not the grounder.
    model = bundled.model
    image = load_image(SAMPLES / "Img_Test_Chair_sit_1.jpg")
    prepared = bundled.prepare_image(image, read_labelme_boxes(SAMPLES / "Img_Test_Chair_sit_1.json"))
    loaded = read_cloud_with_labels(SAMPLES / "Point_Test_Chair_1.txt")
    points = bundled.prepare_cloud(loaded.points).network_points
    # The body cue's feature of the photo's keypoints (a row of NaN where none were found).
    feature = body_feature(prepared.keypoints, prepared.boxes.subject, prepared.boxes.object)
    body = torch.full((1, BODY_FEATURES), float("nan")) if feature is None else torch.from_numpy(feature)[None]
    with torch.inference_mode():
        out = model(prepared.tensor[None], points, prepared.sub_box[None], prepared.obj_box[None],
                    torch.tensor([image.width / image.height]), body)
    record = next(r for r in result["pairs"] if r["cloud"] == "Point_Test_Chair_1.txt" and r["condition"] == "with_photo")
    truth = loaded.labels[:, AFFORDANCE_INDEX["sit"]]
    assert record["AUC"] == pytest.approx(float(per_sample_metrics(out.heatmap.numpy(), truth[None])["AUC"][0]), abs=1e-3)
    assert record["top1"] == AFFORDANCES[int(out.logits.argmax())]
    assert result["summary"]["photos"] == 2 and result["summary"]["pairs"] == 6


@needs_real_dev
@needs_samples
def test_real_dev_protocol(bundled):
    result = measure(REAL_DEV, [SAMPLES], SYNTHPIAD, BUNDLED, grounder=bundled)
    manifest = json.loads((REAL_DEV / "manifest.json").read_text())
    assert sorted(e["photo"] for e in result["per_photo"]) == sorted(m["image"] for m in manifest)
    for entry in result["per_photo"]:
        # Two bundled clouds a class, and the real one for Bag and Chair.
        assert entry["with_photo"]["clouds"] == entry["grey"]["clouds"] == (3 if entry["object"] in ("Bag", "Chair") else 2)
    assert result["summary"]["group_classes"] == ["Microwave"]
    # The summary again from the pairs, by a loop of its own.
    votes = {}
    for r in result["pairs"]:
        votes.setdefault(r["condition"], {}).setdefault(r["photo"], []).append(r["top1_right"])
    for condition, photos in votes.items():
        share = sum(1 if 2 * sum(v) > len(v) else 0.5 if 2 * sum(v) == len(v) else 0 for v in photos.values()) / len(photos)
        assert result["summary"][condition]["top1_photos"] == pytest.approx(100 * share)
    assert result["summary"]["photo_over_grey_points"] == pytest.approx(
        result["summary"]["with_photo"]["top1_photos"] - result["summary"]["grey"]["top1_photos"])
    # The bundled model's figures (docs/model_card.md), kept: the photo decides on real photos.
    summary = result["summary"]
    assert summary["with_photo"]["top1_photos"] >= 80 and summary["with_photo"]["top1_groups"] >= 80
    assert summary["photo_over_grey_points"] >= 25 and summary["with_photo"]["mean_auc"] >= 90
