"""The body cue (IAGConfig.body_cue): keypoints read from the photo, their feature about the object box, the
body head read through the object gate, its fit, and what happens without MediaPipe."""

from __future__ import annotations

import builtins
import logging
import sys

import numpy as np
import pytest
import torch
from PIL import Image

import iag
from iag.constants import AFFORDANCES, BODY_FEATURES, OBJECTS
from iag.data import keypoints as kp
from iag.data.io import BoxPair, load_image, read_labelme_boxes
from iag.data.keypoints import NO_KEYPOINTS, BodyModelError, Keypoints, body_feature
from iag.errors import InputError
from iag.inference import Grounder
from iag.network.checkpoint import load_model, save_checkpoint
from iag.network.model import IAG, IAGConfig
from iag.train.body import fit_body_head

from conftest import ASSETS, SAMPLES
from test_explorer_state import tree  # noqa: F401 (fixture: a tiny PIAD tree of the shared samples)
from test_object_gate import LIGHT, gate_by_hand, inputs

try:
    import mediapipe  # noqa: F401
    HAVE_MEDIAPIPE = True
except ImportError:
    HAVE_MEDIAPIPE = False
needs_samples = pytest.mark.skipif(not SAMPLES.exists(), reason=f"{SAMPLES} not found (the shared real PIAD samples)")
needs_mediapipe = pytest.mark.skipif(not HAVE_MEDIAPIPE, reason="mediapipe (the 'body' extra) is not installed")


# -- the feature --------------------------------------------------------------

def a_pose(width: float = 400.0) -> Keypoints:
    """A standing person left of x = 200: every landmark visible, the right wrist (16) reaching out to x = 190."""
    pose = np.zeros((33, 3), dtype=np.float32)
    pose[:, 2] = 0.9
    pose[:, :2] = (100.0, 150.0)
    places = {0: (100, 40), 11: (80, 80), 12: (120, 80), 13: (75, 130), 14: (150, 110), 15: (70, 170), 16: (190, 120),
              23: (85, 190), 24: (115, 190), 25: (85, 260), 26: (115, 260), 27: (85, 330), 28: (115, 330)}
    for j, xy in places.items():
        pose[j, :2] = xy
    world = np.zeros((33, 3), dtype=np.float32)
    for j, (x, y) in places.items():
        world[j] = ((x - 100) / 200, (y - 190) / 200, 0.0)
    hand = np.array([(185 + i % 5, 115 + i // 5) for i in range(21)], dtype=np.float32)
    return Keypoints(pose, world, hand[None])


def mirrored(keypoints: Keypoints, width: float) -> Keypoints:
    pose = keypoints.pose.copy()
    pose[:, 0] = width - pose[:, 0]
    hands = keypoints.hands.copy()
    hands[..., 0] = width - hands[..., 0]
    return Keypoints(pose, keypoints.pose_world, hands)


def test_the_feature_puts_joints_about_the_object_box():
    obj, sub = (200.0, 100.0, 300.0, 140.0), (60.0, 30.0, 200.0, 340.0)
    f = body_feature(a_pose(), sub, obj)
    assert f.shape == (BODY_FEATURES,) and f.dtype == np.float32
    centre, scale = np.array([250.0, 120.0]), 50.0  # half the box's longer side
    assert f[0] == 1 and f[1] == 0.5  # a person, one hand
    np.testing.assert_allclose(f[2:4], (np.array([130.0, 185.0]) - centre) / scale, rtol=1e-6)
    np.testing.assert_allclose(f[64], np.log(310.0 / 100.0), rtol=1e-6)
    np.testing.assert_allclose(f[4:6], (np.array([100.0, 40.0]) - centre) / scale, rtol=1e-6)  # the nose
    # The near side is the right one (its wrist at 190 is nearer the box): its shoulder first, then the left's.
    np.testing.assert_allclose(f[6:8], (np.array([120.0, 80.0]) - centre) / scale, rtol=1e-6)
    np.testing.assert_allclose(f[8:10], (np.array([80.0, 80.0]) - centre) / scale, rtol=1e-6)
    np.testing.assert_allclose(f[14:16], (np.array([190.0, 120.0]) - centre) / scale, rtol=1e-6)  # near wrist
    assert np.all(f[30:43] == 1)
    # Straight legs: hip and knee angles at -1; the torso points up in the image.
    np.testing.assert_allclose(f[47:49], -1.0, atol=1e-6)
    np.testing.assert_allclose(f[49:51], (0.0, -1.0), atol=1e-6)
    # The hand: its centre, inside the object box's neighbourhood? (x 187 is left of the box: no).
    np.testing.assert_allclose(f[51:53], (a_pose().hands[0].mean(axis=0) - centre) / scale, rtol=1e-5)
    assert f[55] == 0 and f[56] == 1 and f[57:63].sum() == 0


def test_a_photo_and_its_mirror_give_one_feature():
    width = 400.0
    obj, sub = (200.0, 100.0, 300.0, 140.0), (60.0, 30.0, 200.0, 340.0)

    def flip(box):
        return (width - box[2], box[1], width - box[0], box[3])
    np.testing.assert_allclose(body_feature(mirrored(a_pose(), width), flip(sub), flip(obj)),
                               body_feature(a_pose(), sub, obj), atol=1e-5)


def test_nothing_found_gives_no_feature():
    assert body_feature(NO_KEYPOINTS, None, (0, 0, 10, 10)) is None
    # Hands alone are something: the hand-only part is filled, the pose part is zeros.
    hands_only = Keypoints(None, None, a_pose().hands)
    f = body_feature(hands_only, None, (200.0, 100.0, 300.0, 140.0))
    assert f[0] == 0 and f[1] == 0.5 and np.all(f[4:51] == 0) and f[56] == 1


@needs_mediapipe
def test_mediapipe_finds_the_hands_where_the_generator_drew_them():
    """On the bundled renders, every hand MediaPipe finds lies in the subject box SynthPIAD drew around the
    figure's hands and arms (10% margin), and so do the visible wrists of the poses it finds."""
    reader = kp.keypoint_reader()
    hands = hands_inside = wrists = wrists_inside = 0
    for path in sorted((ASSETS / "synthpiad" / "Seen" / "Img" / "Test").rglob("*.jpg")):
        boxes = read_labelme_boxes(str(path).replace("/Img/", "/Box/")[:-4] + ".json")
        if boxes.subject is None:
            continue
        x1, y1, x2, y2 = boxes.subject
        mx, my = 0.1 * (x2 - x1), 0.1 * (y2 - y1)

        def inside(xy) -> bool:
            return x1 - mx <= xy[0] <= x2 + mx and y1 - my <= xy[1] <= y2 + my
        found = reader.read(load_image(path))
        for hand in found.hands:
            hands += 1
            hands_inside += inside(hand.mean(axis=0))
        if found.pose is not None:
            for j in (15, 16):
                if found.pose[j, 2] >= kp.VISIBLE:
                    wrists += 1
                    wrists_inside += inside(found.pose[j])
    assert hands >= 15 and hands_inside >= 0.9 * hands, (hands, hands_inside)
    assert wrists >= 20 and wrists_inside >= 0.85 * wrists, (wrists, wrists_inside)


@needs_mediapipe
def test_a_flat_grey_picture_shows_no_body():
    found = kp.keypoint_reader().read(Image.new("RGB", (320, 240), iag.inference.GREY))
    assert not found.found


# -- without MediaPipe --------------------------------------------------------

def test_a_missing_mediapipe_is_named(monkeypatch):
    real_import = builtins.__import__

    def no_mediapipe(name, *args, **kwargs):
        if name == "mediapipe" or name.startswith("mediapipe."):
            raise ImportError("No module named 'mediapipe'")
        return real_import(name, *args, **kwargs)
    monkeypatch.setattr(builtins, "__import__", no_mediapipe)
    with pytest.raises(BodyModelError, match=r"needs mediapipe 0\.10\.14 \(pip install 'iag-explore\[body\]'\)"):
        kp.KeypointReader()


@needs_mediapipe
def test_a_damaged_or_other_mediapipe_is_named(monkeypatch):
    import mediapipe
    from mediapipe.python.solutions import pose

    def broken(*args, **kwargs):
        raise RuntimeError("Unable to open file at pose_landmark_full.tflite")
    monkeypatch.setattr(pose, "Pose", broken)
    with pytest.raises(BodyModelError, match=r"pose or hand model could not be loaded .*RuntimeError: Unable to open file"
                                             r".*pip install --force-reinstall mediapipe==0\.10\.14"):
        kp.KeypointReader()
    monkeypatch.setattr(mediapipe, "__version__", "0.10.35")
    with pytest.raises(BodyModelError, match=r"found 0\.10\.35 \(later releases ship no pose or hand models\)"):
        kp.KeypointReader()


# -- the network --------------------------------------------------------------

@pytest.fixture(scope="module")
def bodied() -> IAG:
    torch.manual_seed(0)
    model = IAG(IAGConfig(object_gate=True, body_cue=True, body_weight=0.7, body_hidden=16, **LIGHT))
    with torch.no_grad():
        model.body_head.mean.uniform_(-1, 1)
        model.body_head.std.uniform_(0.5, 2)
    return model.eval()


def body_rows(batch: int, seed: int = 0) -> torch.Tensor:
    return torch.randn(batch, BODY_FEATURES, generator=torch.Generator().manual_seed(seed))


def test_the_answer_adds_the_weighted_body_read_through_the_gate(bodied):
    img, points, box = inputs(batch=3)
    body = body_rows(3)
    body[1] = float("nan")  # no body found in the second photo
    with torch.inference_mode():
        out = bodied(img, points, box, box, None, body)
        raw = bodied.body_head(torch.nan_to_num(body))
    head, objects = out.head_logits.double().numpy(), out.object_logits.double().numpy()
    assert torch.isnan(out.body_logits[1]).all() and torch.isfinite(out.body_logits[[0, 2]]).all()
    np.testing.assert_allclose(out.body_logits[[0, 2]].numpy(), raw[[0, 2]].numpy(), rtol=1e-5, atol=1e-6)
    for row in range(3):
        expected = np.log(gate_by_hand(head[row], objects[row]) + 1e-300)
        if row != 1:
            expected = expected + 0.7 * np.log(gate_by_hand(raw[row].double().numpy(), objects[row]) + 1e-300)
        expected = expected - np.logaddexp.reduce(expected)
        got = out.logits[row].double().numpy()
        keep = expected > -30  # affordances the class mixture leaves some mass on
        np.testing.assert_allclose(got[keep], expected[keep], rtol=1e-4, atol=1e-4)


def test_no_body_read_is_the_model_without_the_cue(bodied):
    img, points, box = inputs(batch=2)
    with torch.inference_mode():
        without = bodied(img, points, box, box)
        nothing = bodied(img, points, box, box, None, torch.full((2, BODY_FEATURES), float("nan")))
        gated = bodied.gate(without.head_logits, without.object_logits)
    assert without.body_logits is None
    torch.testing.assert_close(without.logits, gated)
    torch.testing.assert_close(nothing.logits, gated)
    torch.testing.assert_close(nothing.heatmap, without.heatmap)


def test_the_heatmap_does_not_depend_on_the_body(bodied):
    img, points, box = inputs(batch=2)
    with torch.inference_mode():
        a = bodied(img, points, box, box, None, body_rows(2, 1))
        b = bodied(img, points, box, box, None, body_rows(2, 2))
    torch.testing.assert_close(a.heatmap, b.heatmap)
    assert not torch.allclose(a.logits, b.logits)


def test_the_answer_given_the_class_includes_the_body(bodied):
    img, points, box = inputs(batch=1)
    body = body_rows(1)
    with torch.inference_mode():
        out = bodied(img, points, box, box, None, body)
        given = bodied.class_given_logits(out)
    expected = out.head_logits + 0.7 * torch.log_softmax(out.body_logits, dim=1)
    torch.testing.assert_close(given, expected)


@pytest.mark.parametrize("changes, message", [
    (dict(body_cue=True), "body_cue: needs object_gate"),
    (dict(object_gate=True, body_cue=True, body_weight=11.0), r"body_weight: expected a number in \[0, 10\]"),
    (dict(object_gate=True, body_cue=True, body_hidden=0), r"body_hidden: expected a whole number in 4\.\.1024"),
    (dict(object_gate=True, body_cue="yes"), "body_cue: expected true or false"),
])
def test_bad_body_configs_are_refused(changes, message):
    with pytest.raises(InputError, match=message):
        IAGConfig(**changes)


def test_a_body_feature_of_the_wrong_size_is_refused(bodied):
    img, points, box = inputs(batch=1)
    with pytest.raises(InputError, match=rf"body: expected \[B, {BODY_FEATURES}\] body features, got \[1, 7\]"):
        bodied(img, points, box, box, None, torch.zeros(1, 7))


def test_the_body_head_travels_in_the_checkpoint(bodied, tmp_path):
    save_checkpoint(tmp_path / "m.pt", bodied, epoch=1)
    loaded = load_model(tmp_path / "m.pt")
    assert loaded.config == bodied.config
    img, points, box = inputs(batch=2)
    body = body_rows(2)
    with torch.inference_mode():
        torch.testing.assert_close(loaded(img, points, box, box, None, body).logits, bodied(img, points, box, box, None, body).logits)


# -- the grounder -------------------------------------------------------------

class FakeReader:
    def __init__(self, keypoints: Keypoints):
        self.keypoints, self.reads = keypoints, 0

    def read(self, image):
        self.reads += 1
        return self.keypoints


def test_the_grounder_reads_the_body_and_hides_it_with_the_photo(bodied, monkeypatch):
    reader = FakeReader(a_pose())
    monkeypatch.setattr(kp, "keypoint_reader", lambda: reader)
    grounder = Grounder(bodied)
    picture = Image.new("RGB", (400, 360), (90, 60, 30))
    boxes = BoxPair(object=(200.0, 100.0, 300.0, 140.0), subject=(60.0, 30.0, 200.0, 340.0))
    image = grounder.prepare_image(picture, boxes)
    assert reader.reads == 1 and image.keypoints is reader.keypoints
    cloud = grounder.prepare_cloud(np.random.default_rng(0).normal(size=(512, 3)).astype(np.float32))
    result = grounder.ground(image, cloud)
    feature = torch.from_numpy(body_feature(a_pose(), boxes.subject, boxes.object))[None]
    with torch.inference_mode():
        by_hand = torch.softmax(bodied(image.tensor[None], cloud.network_points, image.sub_box[None], image.obj_box[None],
                                       None, feature).logits, dim=1)
    np.testing.assert_allclose(result.probabilities, by_hand[0].numpy(), rtol=1e-4, atol=1e-5)
    assert result.body_probabilities is not None and result.body_weight == 0.7
    assert [name for name, _ in result.body_top("Chair")] == sorted(("sit", "move"), key=lambda n: -result.body_probabilities[AFFORDANCES.index(n)])
    hidden = grounder.without_photo(image)
    assert hidden.keypoints is NO_KEYPOINTS
    assert grounder.ground(hidden, cloud).body_probabilities is None


def test_without_mediapipe_the_grounder_grounds_without_the_body(bodied, monkeypatch, caplog):
    def missing():
        raise BodyModelError("the body cue needs mediapipe 0.10.14 (pip install 'iag-explore[body]'): gone")
    monkeypatch.setattr(kp, "keypoint_reader", missing)
    grounder = Grounder(bodied)
    picture = Image.new("RGB", (200, 200), (90, 60, 30))
    with caplog.at_level(logging.WARNING, logger="iag.data.keypoints"):
        image = grounder.prepare_image(picture, "10,10,150,150")
        grounder.prepare_image(picture, "10,10,150,150")
    assert image.keypoints is None
    assert "pip install 'iag-explore[body]'" in grounder.body_problem
    assert sum("read without the body" in r.message for r in caplog.records) == 1  # said once
    cloud = grounder.prepare_cloud(np.random.default_rng(0).normal(size=(512, 3)).astype(np.float32))
    result = grounder.ground(image, cloud)
    assert result.body_probabilities is None
    with torch.inference_mode():
        out = bodied(image.tensor[None], cloud.network_points, image.sub_box[None], image.obj_box[None])
    np.testing.assert_allclose(result.probabilities, torch.softmax(out.logits, 1)[0].numpy(), rtol=1e-4, atol=1e-5)


# -- the fit ------------------------------------------------------------------

def toy_examples(n: int, seed: int):
    """Chairs: sat on when feature 4 (the nose's x) is below 0, moved otherwise; beds: lay / sit by feature 5."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, BODY_FEATURES)).astype(np.float32)
    objects = ["Chair" if i % 2 else "Bed" for i in range(n)]
    affordances = [("sit" if x[i, 4] < 0 else "move") if o == "Chair" else ("lay" if x[i, 5] < 0 else "sit")
                   for i, o in enumerate(objects)]
    return x, objects, affordances


def test_the_fit_learns_a_rule_and_is_repeatable():
    x, objects, affordances = toy_examples(1000, 0)
    head = fit_body_head(x, objects, affordances, hidden=32)
    again = fit_body_head(x, objects, affordances, hidden=32)
    for a, b in zip(head.state_dict().values(), again.state_dict().values()):
        torch.testing.assert_close(a, b)
    test_x, test_objects, test_affordances = toy_examples(300, 1)
    with torch.no_grad():
        logits = head(torch.from_numpy(test_x))
    right = 0
    for row, (o, a) in enumerate(zip(test_objects, test_affordances)):
        among = iag.constants.OBJECT_AFFORDANCES[o]
        right += max(among, key=lambda name: float(logits[row, AFFORDANCES.index(name)])) == a
    assert right >= 0.85 * len(test_x), right  # chance is a half
    np.testing.assert_allclose(head.mean.numpy(), x.mean(axis=0), rtol=1e-4, atol=1e-5)


def test_the_fit_refuses_bad_examples():
    x, objects, affordances = toy_examples(10, 0)
    with pytest.raises(InputError, match=rf"features: expected \[N >= 2, {BODY_FEATURES}\]"):
        fit_body_head(x[:, :5], objects, affordances)
    with pytest.raises(InputError, match="expected 10 each, got 9 and 10"):
        fit_body_head(x, objects[:9], affordances)
    with pytest.raises(InputError, match=r"unknown names \['Sofa'\]"):
        fit_body_head(x, ["Sofa"] + objects[1:], affordances)


# -- the dataset --------------------------------------------------------------

@needs_mediapipe
def test_dataset_items_carry_the_body_feature():
    from iag.data.piad_dataset import PiadDataset
    dataset = PiadDataset(ASSETS / "synthpiad", "Seen", "test", body=True)
    found = 0
    for index in range(0, len(dataset), 9):
        item = dataset[index]
        assert item["body"].shape == (BODY_FEATURES,)
        found += bool(torch.isfinite(item["body"]).all())
        if torch.isfinite(item["body"]).all():
            boxes = read_labelme_boxes(item["box_path"])
            expected = body_feature(kp.keypoint_reader().read(load_image(item["image_path"])), boxes.subject, boxes.object)
            np.testing.assert_allclose(item["body"].numpy(), expected, rtol=1e-6)
        else:
            assert torch.isnan(item["body"]).all()
    assert found >= 3
    assert "body" not in PiadDataset(ASSETS / "synthpiad", "Seen", "test")[0]


# -- what the explorer says ---------------------------------------------------

@pytest.fixture(scope="module")
def bundled_context(tree):
    from explorer.catalog import DatasetCatalog
    from explorer.context import ExplorerContext
    return ExplorerContext({"demo": Grounder(iag.load_model(ASSETS / "demo_model.pt"))}, DatasetCatalog.scan(tree, "Seen"))


@needs_samples
@needs_mediapipe
def test_the_heatmap_tab_says_what_the_body_said(bundled_context, monkeypatch):
    from explorer.panels.grounding import body_text, photo_decides_text
    from explorer.uploads import read_image_upload
    from test_explorer_state import _state_on

    state = _state_on(bundled_context)  # the shared real Chair photo: a person sitting, with its boxes
    result = state.ground()
    state.ground_without_photo()
    said = result.grounding.body_top(k=3)
    assert said and said[0][0] == "sit"
    # The body's reading by hand: the body head on the photo's own keypoints, among a chair's affordances.
    image = state.image
    boxes = image.boxes
    feature = body_feature(kp.keypoint_reader().read(image.image), boxes.subject, boxes.object)
    model = bundled_context.grounder("demo").model
    with torch.inference_mode():
        logits = model.body_head(torch.from_numpy(feature)[None])[0]
    chair = [AFFORDANCES.index(a) for a in ("sit", "move")]
    p = torch.softmax(logits[chair], 0).numpy()
    assert dict(said) == pytest.approx({"sit": float(p[0]), "move": float(p[1])}, abs=1e-5)
    line = photo_decides_text(state)
    assert line.endswith("The body (pose and hands about the object box) says: "
                         + ", ".join(f"{n} {100 * q:.0f}%" for n, q in said))
    # A photo with no person in it: the line says the body said nothing.
    buffer = __import__("io").BytesIO()
    Image.new("RGB", (96, 64), (128, 128, 128)).save(buffer, format="PNG")
    state.set_image(read_image_upload(buffer.getvalue(), "grey.png"))
    state.ground()
    assert "no person or hand found in the photo" in body_text(state, state.current_result().grounding)


@needs_samples
def test_without_mediapipe_the_explorer_says_the_photo_is_read_without_the_body(tree, monkeypatch):
    from explorer.catalog import DatasetCatalog
    from explorer.context import ExplorerContext
    from explorer.panels.grounding import body_text
    from test_explorer_state import _state_on

    def missing():
        raise BodyModelError("the body cue needs mediapipe 0.10.14 (pip install 'iag-explore[body]'): gone")
    monkeypatch.setattr(kp, "keypoint_reader", missing)
    context = ExplorerContext({"demo": Grounder(iag.load_model(ASSETS / "demo_model.pt"))}, DatasetCatalog.scan(tree, "Seen"))
    state = _state_on(context)
    result = state.ground()
    assert result is not None and result.grounding.body_probabilities is None
    assert body_text(state, result.grounding) == ("*The photo is read without the body*: the body cue needs mediapipe "
                                                  "0.10.14 (pip install 'iag-explore[body]'): gone")


# -- what iag-infer says ------------------------------------------------------

@needs_samples
@needs_mediapipe
def test_iag_infer_says_what_the_body_said(tmp_path, capsys):
    from iag.cli.infer import main

    image, boxes, points = (SAMPLES / f"{n}" for n in ("Img_Test_Chair_sit_1.jpg", "Img_Test_Chair_sit_1.json",
                                                       "Point_Test_Chair_1.txt"))
    code = main(["--checkpoint", str(ASSETS / "demo_model.pt"), "--image", str(image), "--boxes", str(boxes),
                 "--points", str(points), "--out", str(tmp_path / "chair.npz")])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    line = next(line for line in printed.out.splitlines() if line.startswith("the body (pose and hands about the object box) says: "))
    said = [(n, float(p)) for n, p in (item.split() for item in line.split(": ", 1)[1].split(", "))]
    grounder = Grounder(iag.load_model(ASSETS / "demo_model.pt"))
    result = grounder.ground(grounder.prepare_image(load_image(image), read_labelme_boxes(boxes)),
                             grounder.prepare_cloud(iag.data.io.read_piad_points(points).points))
    assert [n for n, _ in said] == [n for n, _ in result.body_top(k=3)] and said[0][0] == "sit"
    assert [p for _, p in said] == pytest.approx([p for _, p in result.body_top(k=3)], abs=6e-4)


@needs_samples
@needs_mediapipe
def test_mediapipes_start_up_notes_are_kept_off_the_terminal():
    import subprocess

    code = ("from iag.data.keypoints import keypoint_reader; from iag.data.io import load_image; import sys; "
            f"k = keypoint_reader().read(load_image({str(SAMPLES / 'Img_Test_Chair_sit_1.jpg')!r})); print(k.pose is not None)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "True" and done.stderr == ""


# -- make_assets --------------------------------------------------------------

def test_make_assets_without_mediapipe_says_so_and_writes_nothing(tmp_path, monkeypatch, capsys, bodied):
    sys.path.insert(0, str(ASSETS.parent / "scripts"))
    import make_assets

    def missing():
        raise BodyModelError("the body cue needs mediapipe 0.10.14 (pip install 'iag-explore[body]'): gone")
    monkeypatch.setattr(iag.train.body, "keypoint_reader", missing)
    gated = IAG(IAGConfig(object_gate=True, **LIGHT)).eval()
    save_checkpoint(tmp_path / "start.pt", gated, epoch=1)
    out = tmp_path / "out"
    out.mkdir()
    code = make_assets.main(["--model-only", "--from-model", str(tmp_path / "start.pt"), "--out", str(out),
                             "--body-head", str(ASSETS / "synthpiad")])
    assert code == 2
    assert "make_assets: error: the body cue needs mediapipe 0.10.14" in capsys.readouterr().err
    assert list(out.iterdir()) == []


def test_make_assets_adds_a_fitted_body_head(tmp_path, monkeypatch):
    """With keypoints read (here, a fake reader with one person for every render), the model written carries the
    body head fitted on the roots' training renders and the weight asked for; every other weight is the start's."""
    sys.path.insert(0, str(ASSETS.parent / "scripts"))
    import make_assets

    monkeypatch.setattr(iag.train.body, "keypoint_reader", lambda: FakeReader(a_pose()))
    torch.manual_seed(0)
    gated = IAG(IAGConfig(object_gate=True, **LIGHT)).eval()
    save_checkpoint(tmp_path / "start.pt", gated, epoch=1)
    out = tmp_path / "out"
    out.mkdir()
    assert make_assets.main(["--model-only", "--from-model", str(tmp_path / "start.pt"), "--out", str(out),
                             "--body-head", str(ASSETS / "synthpiad"), "--body-hidden", "8", "--body-weight", "0.3"]) == 0
    written = load_model(out / "demo_model.pt")
    assert written.config.body_cue and written.config.body_weight == 0.3 and written.config.body_hidden == 8
    start = gated.state_dict()
    for key, value in written.state_dict().items():
        if not key.startswith("body_head."):
            torch.testing.assert_close(value, start[key])
    renders = sorted((ASSETS / "synthpiad").glob("*/Img/Train/*/*/*.jpg"))
    assert len(renders) >= 10
    features = []
    for render in renders:
        boxes = read_labelme_boxes(str(render).replace("/Img/", "/Box/")[:-4] + ".json")
        features.append(body_feature(a_pose(), boxes.subject, boxes.object))
    np.testing.assert_allclose(written.body_head.mean.numpy(), np.mean(features, axis=0), rtol=1e-4, atol=1e-5)
