"""iag.evaluation.studies: batched studies against one-pair-at-a-time forwards, branch counts, robustness, selection."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from iag.evaluation import studies
from iag.constants import AFFORDANCE_INDEX, AFFORDANCES
from iag.data.corrupt import corrupt, corruption_rng
from iag.errors import FileFormatError, InputError
from iag.inference import Grounder
from iag.data.io import BoxPair, boxes_to_network, image_to_tensor, normalize_cloud, read_piad_points
from iag.network.model import IAG, IAGConfig

from conftest import SAMPLES
needs_samples = pytest.mark.skipif(not SAMPLES.is_dir(), reason=f"PIAD samples not found at {SAMPLES}")

SMALL = dict(image_backbone="mobilenet_v3_small", dim=64, point_width=0.125, group_scale=0.25)  # fast; studies do not depend on size
BOXES = BoxPair(object=(40.0, 60.0, 200.0, 220.0), subject=(10.0, 5.0, 150.0, 230.0))


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def model() -> IAG:
    torch.manual_seed(0)
    return IAG(IAGConfig(**SMALL)).eval()


@pytest.fixture(scope="module")
def image() -> Image.Image:
    rng = np.random.default_rng(1)
    return Image.fromarray(rng.integers(0, 256, (240, 320, 3), dtype=np.uint8))


def make_cloud(seed: int, n: int = 2048) -> np.ndarray:
    """A stretched, shifted ellipsoid surface (raw coordinates, not normalised)."""
    rng = np.random.default_rng(seed)
    v = rng.standard_normal((n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return (v * rng.uniform(0.3, 2.0, 3) + rng.normal(0, 3, 3)).astype(np.float32)


def direct(model: IAG, image: Image.Image, boxes: BoxPair, points: np.ndarray):
    """One pair through the network, built from the preprocessing functions (2048-point clouds)."""
    sub, obj = boxes_to_network(boxes, image.size)
    xyz = torch.from_numpy(np.ascontiguousarray(normalize_cloud(points)[0].T))[None]
    with torch.inference_mode():
        out = model(image_to_tensor(image)[None], xyz, sub[None], obj[None])
    return out.heatmap[0].numpy(), torch.softmax(out.logits[0], 0).numpy()


class CallCounter:
    """Counts forward calls of a submodule through a hook."""

    def __init__(self, module: torch.nn.Module):
        self.calls = 0
        self.handle = module.register_forward_hook(self._hook)

    def _hook(self, *_):
        self.calls += 1

    def close(self):
        self.handle.remove()


def independent_sim(p: np.ndarray, t: np.ndarray) -> float:
    p = p.astype(np.float64) / (p.sum() + 1e-12)
    t = t.astype(np.float64) / (t.sum() + 1e-12)
    return float(np.minimum(p, t).sum())


# --------------------------------------------------------------------- one image, many clouds


@pytest.fixture(scope="module")
def clouds() -> list[np.ndarray]:
    return [make_cloud(s) for s in range(3)]


@pytest.fixture(scope="module")
def study(model, image, clouds):
    """The study once, with the forward calls of each branch counted."""
    image_calls, point_calls = CallCounter(model.img_encoder), CallCounter(model.point_encoder)
    try:
        cells = studies.one_image_many_clouds(Grounder(model, batch_size=16), image, BOXES, clouds)
    finally:
        image_calls.close()
        point_calls.close()
    return cells, image_calls.calls, point_calls.calls


def test_one_image_many_clouds_equals_one_pair_at_a_time(model, image, clouds, study):
    cells, _, _ = study
    assert [c.name for c in cells] == [f"cloud {i}" for i in range(len(clouds))]
    for cloud, cell in zip(clouds, cells):
        heatmap, probabilities = direct(model, image, BOXES, cloud)
        np.testing.assert_allclose(cell.heatmap, heatmap, atol=1e-4)
        assert cell.affordance == AFFORDANCES[int(np.argmax(probabilities))]
        assert cell.probability == pytest.approx(float(probabilities.max()), abs=1e-4)
        assert cell.grounding.top[0] == (cell.affordance, pytest.approx(cell.probability))
        np.testing.assert_array_equal(cell.points, cloud)
        assert cell.ground_truth is None and cell.metrics is None and cell.sim is None


def test_image_branch_runs_once_and_each_cloud_is_encoded_once(study, clouds):
    _, image_calls, point_calls = study
    assert image_calls == 1
    assert point_calls == len(clouds)


def test_prepared_clouds_are_reused_and_small_batches_agree(model, image, clouds, study):
    grounder = Grounder(model, batch_size=2)
    prepared = [grounder.prepare_cloud(c) for c in clouds]
    image_calls, point_calls = CallCounter(model.img_encoder), CallCounter(model.point_encoder)
    try:
        cells = studies.one_image_many_clouds(grounder, image, BOXES, prepared)
    finally:
        image_calls.close()
        point_calls.close()
    assert point_calls.calls == 0  # the cached encodings are used
    assert image_calls.calls == 1  # batches of 2 and 1; the trunk's feature map is kept from the first
    for a, b in zip(cells, study[0]):
        np.testing.assert_allclose(a.heatmap, b.heatmap, atol=1e-4)


def test_clouds_of_other_sizes_match_unbatched_grounding(model, image):
    grounder = Grounder(model)
    prepared = [grounder.prepare_cloud(make_cloud(10, 1500)), grounder.prepare_cloud(make_cloud(11, 3000))]
    cells = studies.one_image_many_clouds(grounder, image, BOXES, prepared)
    prepared_image = grounder.prepare_image(image, BOXES)
    for cloud, cell in zip(prepared, cells):
        single = grounder.ground(prepared_image, cloud)
        assert cell.heatmap.shape == (cloud.num_points,)
        np.testing.assert_allclose(cell.heatmap, single.heatmap, atol=1e-4)


def test_ground_truth_gives_metrics(model, image, clouds):
    grounder = Grounder(model)
    prepared = [grounder.prepare_cloud(c) for c in clouds[:2]]
    truth = [(c[:, 1] > np.median(c[:, 1])).astype(np.float32) for c in clouds[:2]]
    cells = studies.one_image_many_clouds(grounder, image, BOXES, prepared, labels=[truth[0], None])
    assert cells[0].sim == pytest.approx(independent_sim(cells[0].heatmap, truth[0]), abs=1e-6)
    assert cells[0].metrics["MAE"] == pytest.approx(float(np.abs(cells[0].heatmap - truth[0]).mean()), abs=1e-6)
    assert cells[1].metrics is None
    # 17-column labels need the affordance; its column is the truth.
    full = np.zeros((2048, len(AFFORDANCES)), np.float32)
    full[:, AFFORDANCE_INDEX["sit"]] = truth[0]
    with pytest.raises(InputError, match="affordance"):
        studies.one_image_many_clouds(grounder, image, BOXES, prepared[:1], labels=[full])
    cell = studies.one_image_many_clouds(grounder, image, BOXES, prepared[:1], labels=[full], affordance="sit")[0]
    np.testing.assert_array_equal(cell.ground_truth, truth[0])
    assert cell.sim == pytest.approx(cells[0].sim, abs=1e-5)


@needs_samples
def test_piad_files_bring_labels_and_classes(model):
    image, boxes = SAMPLES / "Img_Test_Bag_lift_1.jpg", SAMPLES / "Img_Test_Bag_lift_1.json"
    clouds = [SAMPLES / "Point_Test_Bag_1.txt", SAMPLES / "Point_Test_Chair_1.txt"]
    cells = studies.one_image_many_clouds(model, image, boxes, clouds)
    assert [c.name for c in cells] == ["Point_Test_Bag_1", "Point_Test_Chair_1"]
    assert [c.object_class for c in cells] == ["Bag", "Chair"]
    bag = read_piad_points(clouds[0])
    # The image's name says "lift": the truth is the lift column.
    np.testing.assert_array_equal(cells[0].ground_truth, bag.labels[:, AFFORDANCE_INDEX["lift"]])
    assert cells[0].sim == pytest.approx(independent_sim(cells[0].heatmap, cells[0].ground_truth), abs=1e-6)
    assert cells[1].ground_truth.max() == 0  # chairs cannot be lifted in PIAD


# --------------------------------------------------------------------- one cloud, many images


def test_one_cloud_many_images_encodes_the_cloud_once(model):
    rng = np.random.default_rng(5)
    images = [Image.fromarray(rng.integers(0, 256, (200 + 20 * i, 260, 3), dtype=np.uint8)) for i in range(3)]
    boxes = [BoxPair((20.0 + i, 30.0, 180.0, 150.0 + i), None if i % 2 else (5.0, 5.0, 120.0, 190.0)) for i in range(3)]
    cloud = make_cloud(7)
    image_calls, point_calls = CallCounter(model.img_encoder), CallCounter(model.point_encoder)
    try:
        cells = studies.one_cloud_many_images(model, cloud, list(zip(images, boxes)))
    finally:
        image_calls.close()
        point_calls.close()
    assert point_calls.calls == 1
    assert image_calls.calls == 1  # the three images in one batch
    assert [c.name for c in cells] == [f"image {i}" for i in range(3)]
    xyz = torch.from_numpy(np.ascontiguousarray(normalize_cloud(cloud)[0].T))[None]
    with torch.inference_mode():
        encoding = model.encode_points(xyz)
        for img, box, cell in zip(images, boxes, cells):
            sub, obj = boxes_to_network(box, img.size)
            out = model(image_to_tensor(img)[None], encoding, sub[None], obj[None])
            np.testing.assert_allclose(cell.heatmap, out.heatmap[0].numpy(), atol=1e-4)
            assert cell.probability == pytest.approx(float(torch.softmax(out.logits[0], 0).max()), abs=1e-4)


@needs_samples
def test_each_image_affordance_picks_its_truth_column(model):
    cloud = SAMPLES / "Point_Test_Bag_1.txt"
    pairs = [(SAMPLES / "Img_Test_Bag_lift_1.jpg", SAMPLES / "Img_Test_Bag_lift_1.json"),
             (SAMPLES / "Img_Test_Chair_sit_1.jpg", SAMPLES / "Img_Test_Chair_sit_1.json")]
    cells = studies.one_cloud_many_images(model, cloud, pairs)
    labels = read_piad_points(cloud).labels
    np.testing.assert_array_equal(cells[0].ground_truth, labels[:, AFFORDANCE_INDEX["lift"]])
    np.testing.assert_array_equal(cells[1].ground_truth, labels[:, AFFORDANCE_INDEX["sit"]])
    overridden = studies.one_cloud_many_images(model, cloud, pairs, affordances=["grasp", None])
    np.testing.assert_array_equal(overridden[0].ground_truth, labels[:, AFFORDANCE_INDEX["grasp"]])
    assert [c.name for c in cells] == ["Img_Test_Bag_lift_1", "Img_Test_Chair_sit_1"]


# --------------------------------------------------------------------- robustness


def test_robustness_conditions_points_and_truth(model, image):
    cloud = make_cloud(3)
    truth = np.clip(cloud[:, 0] - cloud[:, 0].mean(), 0, None).astype(np.float32)
    truth /= truth.max()
    levels = {"rotate_so3": 0.5, "partial": 0.2, "jitter_relative": 0.02, "dropout": 0.4}
    cells = studies.robustness(model, image, BOXES, cloud, tuple(levels), levels=levels, labels=truth, seed=3)
    assert len(cells) == 1 + len(levels)
    assert [c.name for c in cells] == ["clean"] + [f"{k} {v:g}" for k, v in levels.items()]
    np.testing.assert_array_equal(cells[0].point_index, np.arange(2048))
    np.testing.assert_array_equal(cells[0].ground_truth, truth)
    for j, cell in enumerate(cells[1:]):
        kind, level = cell.name.split()
        expected = corrupt(cloud.astype(np.float64), kind, float(level), corruption_rng(3, j))
        np.testing.assert_array_equal(cell.point_index, expected.index)
        np.testing.assert_allclose(cell.points, expected.points.astype(np.float32))
        np.testing.assert_array_equal(cell.ground_truth, truth[expected.index])
        assert cell.sim == pytest.approx(independent_sim(cell.heatmap, cell.ground_truth), abs=1e-6)
    partial, dropout = cells[2], cells[4]
    assert len(np.unique(partial.point_index)) == 2048 - round(0.2 * 2048)
    assert len(np.unique(dropout.point_index)) == 2048 - round(0.4 * 2048)
    # Batched corrupted clouds equal grounding each alone.
    for cell in (cells[1], partial):
        np.testing.assert_allclose(cell.heatmap, direct(model, image, BOXES, cell.points)[0], atol=1e-4)


def test_robustness_levels_lists_defaults_and_repeatability(model, image):
    cloud = make_cloud(4)
    cells = studies.robustness(model, image, BOXES, cloud, ("dropout",), levels=[0.1, 0.5], include_clean=False, seed=2)
    assert [c.name for c in cells] == ["dropout 0.1", "dropout 0.5"]
    again = studies.robustness(model, image, BOXES, cloud, "dropout", levels=0.1, include_clean=False, seed=2)
    np.testing.assert_array_equal(again[0].point_index, cells[0].point_index)
    np.testing.assert_allclose(again[0].heatmap, cells[0].heatmap, atol=1e-6)
    default = studies.robustness(model, image, BOXES, cloud, ("jitter_relative",))
    assert [c.name for c in default] == ["clean", "jitter_relative 0.01"]
    assert default[0].ground_truth is None and default[1].metrics is None


def test_robustness_rejects_unknown_kinds_and_levels(model, image):
    cloud = make_cloud(4)
    with pytest.raises(InputError, match="unknown corruption"):
        studies.robustness(model, image, BOXES, cloud, ("melt",))
    with pytest.raises(InputError, match="partial"):
        studies.robustness(model, image, BOXES, cloud, ("partial",), levels=1.5)
    with pytest.raises(InputError, match="not a number"):
        studies.robustness(model, image, BOXES, cloud, ("jitter_relative",), levels=["x"])


# --------------------------------------------------------------------- model comparison


def test_compare_models_grounds_each_model(model, image):
    torch.manual_seed(1)
    baseline = IAG(IAGConfig.baseline(**SMALL)).eval()
    cloud = make_cloud(8)
    cells = studies.compare_models([model, baseline], image, BOXES, cloud)
    assert [c.name for c in cells] == ["IAG", "Baseline"]
    for m, cell in zip((model, baseline), cells):
        np.testing.assert_allclose(cell.heatmap, direct(m, image, BOXES, cloud)[0], atol=1e-4)
    assert not np.allclose(cells[0].heatmap, cells[1].heatmap, atol=1e-3)
    named = studies.compare_models({"ours": model}, image, BOXES, cloud)
    assert [c.name for c in named] == ["ours"]
    np.testing.assert_allclose(named[0].heatmap, cells[0].heatmap, atol=1e-6)
    assert studies.model_name(model) == "IAG"
    assert studies.model_name(IAG(IAGConfig(**SMALL, use_arm=False))) == "IAG w/o ARM"


# --------------------------------------------------------------------- inputs


def test_bad_inputs_raise_input_errors(model, image, tmp_path):
    cloud = make_cloud(9)
    with pytest.raises(InputError, match="at least one cloud"):
        studies.one_image_many_clouds(model, image, BOXES, [])
    with pytest.raises(InputError, match="sequence of clouds"):
        studies.one_image_many_clouds(model, image, BOXES, cloud)
    with pytest.raises(InputError, match=r"clouds\[1\]"):
        studies.one_image_many_clouds(model, image, BOXES, [cloud, np.zeros((5, 2))])
    with pytest.raises(InputError, match="2 label arrays for 1 clouds"):
        studies.one_image_many_clouds(model, image, BOXES, [cloud], labels=[None, None])
    with pytest.raises(InputError, match=r"labels\[0\]"):
        studies.one_image_many_clouds(model, image, BOXES, [cloud], labels=[np.zeros(7)])
    with pytest.raises(InputError, match="affordance"):
        studies.one_image_many_clouds(model, image, BOXES, [cloud], affordance="fly")
    with pytest.raises(InputError, match="boxes are needed"):
        studies.one_image_many_clouds(model, image, None, [cloud])
    with pytest.raises(InputError, match="grounder_or_model"):
        studies.one_image_many_clouds("model", image, BOXES, [cloud])
    with pytest.raises(FileFormatError, match="missing.txt"):
        studies.one_image_many_clouds(model, image, BOXES, [tmp_path / "missing.txt"])
    with pytest.raises(InputError, match="object"):
        studies.one_image_many_clouds(model, image, BoxPair((300.0, 10.0, 20.0, 50.0)), [cloud])
    with pytest.raises(InputError, match="2 for 1 images"):
        studies.one_cloud_many_images(model, cloud, [(image, BOXES)], affordances=["sit", "lay"])
    with pytest.raises(InputError, match="at least one model"):
        studies.compare_models([], image, BOXES, cloud)


def test_parse_affordance_and_image_affordance():
    assert studies.parse_affordance("Sit") == "sit"
    assert studies.parse_affordance(0) == "grasp"
    assert studies.parse_affordance(None) is None
    with pytest.raises(InputError):
        studies.parse_affordance(17)
    assert studies.image_affordance("Img_Test_Bag_lift_1.jpg") == "lift"
    assert studies.image_affordance("holiday.jpg") is None


# --------------------------------------------------------------------- choosing clouds


def write_piad(path: Path, object_class: str, n: int = 4) -> Path:
    rows = [f"id{i} {object_class} {i} 0 0 " + " ".join(["0"] * 17) for i in range(n)]
    path.write_text("\n".join(rows) + "\n")
    return path


@pytest.fixture
def cloud_files(tmp_path) -> list[Path]:
    files = [write_piad(tmp_path / f"Point_Test_{c}_{i}.txt", c) for c, i in
             (("Bag", 1), ("Bag", 2), ("Bag", 3), ("Chair", 1), ("Chair", 2), ("Mug", 1))]
    files.append(write_piad(tmp_path / "scan.txt", "Knife"))  # class from the first line
    np.save(tmp_path / "other.npy", np.zeros((10, 3)))
    files.append(tmp_path / "other.npy")
    return files


def test_list_clouds_reads_classes_from_names_or_first_lines(cloud_files):
    entries = studies.list_clouds(cloud_files)
    classes = {e.path.name: e.object_class for e in entries}
    assert classes["Point_Test_Bag_2.txt"] == "Bag"
    assert classes["scan.txt"] == "Knife"
    assert classes["other.npy"] is None
    assert [e.path for e in entries] == sorted(cloud_files, key=str)
    with pytest.raises(FileFormatError, match="nope.txt"):
        studies.list_clouds([cloud_files[0].parent / "nope.txt"])


def test_same_and_other_class_selection(cloud_files):
    bags = studies.same_class_clouds(cloud_files, "Bag")
    assert [p.name for p in bags] == ["Point_Test_Bag_1.txt", "Point_Test_Bag_2.txt", "Point_Test_Bag_3.txt"]
    assert [p.name for p in studies.same_class_clouds(cloud_files, "Bag", exclude=[bags[0]])] == [
        "Point_Test_Bag_2.txt", "Point_Test_Bag_3.txt"]
    two = studies.same_class_clouds(cloud_files, "Bag", count=2, seed=1)
    assert len(two) == 2 and set(two) <= set(bags)
    assert two == studies.same_class_clouds(cloud_files, "Bag", count=2, seed=1)
    others = studies.other_class_clouds(cloud_files, "Bag")
    assert {p.name for p in others} == {"Point_Test_Chair_1.txt", "Point_Test_Chair_2.txt", "Point_Test_Mug_1.txt", "scan.txt"}
    # Classes take turns: three picks cover Chair, Mug and Knife.
    picked = studies.other_class_clouds(cloud_files, "Bag", count=3, seed=0)
    assert {studies.list_clouds([p])[0].object_class for p in picked} == {"Chair", "Mug", "Knife"}
    with pytest.raises(InputError, match="object_class"):
        studies.same_class_clouds(cloud_files, "Spaceship")


@needs_samples
def test_selection_from_a_piad_dataset(tmp_path):
    from iag.data.piad_dataset import PiadDataset

    root = tmp_path / "PIAD" / "Seen"
    root.mkdir(parents=True)
    for path in SAMPLES.iterdir():
        shutil.copy(path, root / path.name)
    dataset = PiadDataset(tmp_path / "PIAD", "Seen", "test")
    entries = studies.list_clouds(dataset)
    assert [(e.path.name, e.object_class) for e in entries] == [("Point_Test_Bag_1.txt", "Bag"), ("Point_Test_Chair_1.txt", "Chair")]
    assert [p.name for p in studies.other_class_clouds(dataset, "Bag")] == ["Point_Test_Chair_1.txt"]
