"""The photo names the object's class too (IAGConfig.photo_object): the trunk's ImageNet classifier on a crop
of the object box, summed into PIAD's classes, joins the object head in the gate."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from PIL import Image

import iag
from iag.network.backbones import pretrained_trunk_file
from iag.network.checkpoint import load_model, save_checkpoint
from iag.constants import OBJECTS
from iag.errors import CheckpointError, InputError
from iag.network.imagenet_classes import IMAGENET_CLASSES, photo_class_matrix
from iag.network.model import IAG, IAGConfig
from iag.train.trunk_weights import load_image_weights, load_imagenet_classifier
from test_backbones import HAVE_WEIGHTS, needs_weights

LITE = dict(image_backbone="efficientnet_lite0", dim=64, point_width=0.125, group_scale=0.25, object_gate=True)


@pytest.fixture(scope="module")
def photo_model() -> IAG:
    """ImageNet's trunk and classifier where the package is installed (the test extra), else random weights
    with a classifier wide enough that its softmax is far from flat."""
    torch.manual_seed(0)
    model = IAG(IAGConfig(photo_object=True, **LITE))
    if HAVE_WEIGHTS:
        load_image_weights(model, "imagenet")
        load_imagenet_classifier(model)
    else:
        with torch.no_grad():
            model.img_encoder.model._fc.weight.normal_(0.0, 5.0)
    return model.eval()


def test_the_table_names_imagenet_classes_by_their_own_names():
    from torchvision.models._meta import _IMAGENET_CATEGORIES

    assert list(IMAGENET_CLASSES) == list(OBJECTS)
    used = [index for entries in IMAGENET_CLASSES.values() for index, _ in entries]
    assert len(used) == len(set(used))  # no ImageNet class stands for two PIAD classes
    for entries in IMAGENET_CLASSES.values():
        for index, name in entries:
            assert _IMAGENET_CATEGORIES[index] == name
    matrix = photo_class_matrix()
    np.testing.assert_allclose(matrix.sum(axis=1), 1.0, rtol=1e-6)
    assert matrix[504, OBJECTS.index("Mug")] == 1.0 and matrix[414, OBJECTS.index("Bag")] == 1.0
    np.testing.assert_allclose(matrix[0], 1 / len(OBJECTS))  # a tench says nothing about the object


def test_classify_photo_reads_a_square_crop_about_the_object_box(photo_model):
    """Against a crop made another way: a box whose 1.1x square is the image's centre 112 pixels, so that the
    crop is that region upsampled twice (bilinear, pixel centres), and the 1000 classes summed by hand."""
    g = torch.Generator().manual_seed(3)
    img = torch.randn(1, 3, 224, 224, generator=g)
    half = 56 / 1.1  # a square box of side 112 / 1.1 about (112, 112)
    box = torch.tensor([[112 - half, 112 - half * 0.6, 112 + half, 112 + half * 0.6]])  # its longer side is x
    got = photo_model.classify_photo(img, box)
    wider = F.interpolate(img[:, :, 55:169, 55:169], size=(228, 228), mode="bilinear", align_corners=False)
    _assert_reads_the_crop(photo_model, got, wider[:, :, 2:226, 2:226])
    np.testing.assert_allclose(float(got.exp().sum()), 1.0, rtol=1e-5)
    elsewhere = photo_model.classify_photo(img, torch.tensor([[0.0, 0.0, 60.0, 90.0]]))
    assert float((elsewhere - got).abs().max()) > 1e-3  # another box, another reading: the test can fail


def test_the_crop_is_square_in_the_photos_own_pixels(photo_model):
    """A photo twice as wide as tall, squashed to 224x224: a box square in the tensor is 2:1 in the photo, so its
    crop is the tensor's centre 56 columns by 112 rows (a square of the photo), upsampled 4x and 2x."""
    g = torch.Generator().manual_seed(4)
    img = torch.randn(1, 3, 224, 224, generator=g)
    half = 28 / 1.1  # the box's photo width 2 * 56 / 1.1 (in the tensor's row pixels): its longer side
    box = torch.tensor([[112 - half, 112 - half, 112 + half, 112 + half]])
    got = photo_model.classify_photo(img, box, torch.tensor([2.0]))
    wider = F.interpolate(img[:, :, 55:169, 83:141], size=(228, 232), mode="bilinear", align_corners=False)
    _assert_reads_the_crop(photo_model, got, wider[:, :, 2:226, 4:228])
    squashed = photo_model.classify_photo(img, box)  # as if the photo were square: another crop, another reading
    assert float((squashed - got).abs().max()) > 1e-3
    torch.testing.assert_close(photo_model.classify_photo(img, box, torch.tensor([1.0])), squashed)
    for bad in (torch.tensor([0.0]), torch.tensor([float("nan")]), torch.tensor([1.0, 2.0])):
        with pytest.raises(InputError, match="image_aspect"):
            photo_model.classify_photo(img, box, bad)


def _assert_reads_the_crop(model: IAG, got: torch.Tensor, crop: torch.Tensor) -> None:
    """``got`` (classify_photo's log-probabilities) is the classifier on ``crop``, its 1000 classes summed by hand."""
    with torch.no_grad():
        _assert_reads_probabilities(got, torch.softmax(model.img_encoder.model(crop), dim=1))


def _assert_reads_probabilities(got: torch.Tensor, imagenet: torch.Tensor) -> None:
    """``got`` ``[1, 23]`` is ``imagenet`` ``[1, 1000]`` (ImageNet probabilities), its classes summed by hand."""
    q = imagenet[0].double().numpy()
    named = {index for entries in IMAGENET_CLASSES.values() for index, _ in entries}
    rest = sum(q[k] for k in range(1000) if k not in named)
    expected = [sum(q[index] for index, _ in IMAGENET_CLASSES[name]) + rest / len(OBJECTS) for name in OBJECTS]
    np.testing.assert_allclose(got.exp()[0].double().numpy(), expected, rtol=2e-4, atol=1e-7)


def test_the_gate_takes_the_product_of_the_cloud_and_the_photo(photo_model):
    g = torch.Generator().manual_seed(1)
    img, points = torch.randn(2, 3, 224, 224, generator=g), torch.randn(2, 3, 512, generator=g)
    sub, obj = torch.tensor([[0.0, 0, 100, 200]] * 2), torch.tensor([[50.0, 40, 210, 190], [10.0, 10, 80, 60]])
    with torch.no_grad():
        out = photo_model(img, points, sub, obj)
        photo = photo_model.classify_photo(img, obj)
        torch.testing.assert_close(out.photo_object_logits, photo)
        torch.testing.assert_close(out.gate_object_logits, out.object_logits + photo)
        torch.testing.assert_close(out.logits, photo_model.gate(out.head_logits, out.object_logits + photo))
        # The same weights without the photo: the cloud's reading and the heatmap are unchanged, the gate is not.
        plain = IAG(IAGConfig(**LITE)).eval()
        plain.load_state_dict(photo_model.state_dict())
        alone = plain(img, points, sub, obj)
    torch.testing.assert_close(alone.object_logits, out.object_logits)
    torch.testing.assert_close(alone.heatmap, out.heatmap)
    torch.testing.assert_close(alone.logits, plain.gate(out.head_logits, out.object_logits))
    assert not torch.allclose(alone.logits, out.logits)
    assert alone.photo_object_logits is None and alone.gate_object_logits is alone.object_logits


def test_an_image_encoding_without_the_photo_is_refused(photo_model):
    g = torch.Generator().manual_seed(2)
    img, points = torch.randn(1, 3, 224, 224, generator=g), torch.randn(1, 3, 512, generator=g)
    box = torch.tensor([[10.0, 10, 200, 200]])
    with torch.no_grad():
        encoding = photo_model.encode_regions(photo_model.image_feature_map(img), box, box)
        with pytest.raises(InputError, match="no photo_object_logits"):
            photo_model(encoding, points, None, None)


def test_photo_object_needs_the_object_gate_and_old_configs_load_without_it():
    with pytest.raises(InputError, match="photo_object: needs object_gate"):
        IAGConfig(image_backbone="efficientnet_lite0", photo_object=True)
    with pytest.raises(InputError, match="photo_object: expected true or false"):
        IAGConfig(object_gate=True, photo_object="yes")
    old = {k: v for k, v in IAGConfig(**LITE).to_dict().items() if k != "photo_object"}
    assert IAGConfig.from_dict(old).photo_object is False
    with pytest.raises(InputError, match="does not read the class from the photo"):
        IAG(IAGConfig(**LITE)).classify_photo(torch.zeros(1, 3, 224, 224), torch.tensor([[0.0, 0, 10, 10]]))


def test_the_grounder_caches_the_photo_and_reports_each_reading(photo_model, tmp_path):
    path = tmp_path / "photo.pt"
    save_checkpoint(path, photo_model)
    model = load_model(path)
    assert model.config.photo_object
    grounder = iag.Grounder(model, top_k=3)
    rng = np.random.default_rng(0)
    clouds = [grounder.prepare_cloud(rng.normal(size=(600, 3)).astype(np.float32) * s) for s in (1.0, [1.0, 0.2, 1.0])]
    picture = Image.fromarray(rng.integers(0, 255, (120, 160, 3), dtype=np.uint8))
    image = grounder.prepare_image(picture, "10,10,100,90")
    first = grounder.ground(image, clouds[0])
    again = grounder.ground(image, clouds[0])  # the reading now comes from the cache
    np.testing.assert_array_equal(first.probabilities, again.probabilities)
    assert len(first.cloud_classes) == len(first.photo_classes) == len(first.object_classes) == 3
    # Each reading by hand: the photo's from classify_photo, the gate's from the sum with the cloud's.
    with torch.no_grad():
        photo = model.classify_photo(image.tensor[None], image.obj_box[None], torch.tensor([160 / 120]))[0]
        cloud = clouds[0].encoding.object_logits[0]
    for got, logits in ((first.photo_classes, photo), (first.cloud_classes, cloud), (first.object_classes, cloud + photo)):
        p = torch.softmax(logits, 0)
        best = torch.argsort(p, descending=True)[:3]
        assert [name for name, _ in got] == [OBJECTS[int(k)] for k in best]
        np.testing.assert_allclose([share for _, share in got], p[best].numpy(), rtol=1e-5)
    # Another box on the same picture is read anew; one image on many clouds equals each alone.
    moved = grounder.prepare_tensor(image.tensor, image.image_size, "60,30,150,110")
    with torch.no_grad():
        expected = torch.softmax(model.classify_photo(moved.tensor[None], moved.obj_box[None], torch.tensor([160 / 120]))[0], 0)
    assert float((expected - torch.softmax(photo, 0)).abs().max()) > 1e-4
    moved_classes = grounder.ground(moved, clouds[0]).photo_classes
    np.testing.assert_allclose([share for _, share in moved_classes], torch.sort(expected, descending=True).values[:3].numpy(),
                               rtol=1e-5)
    together = grounder.ground_many_clouds(image, clouds)
    for a, cloud in zip(together, clouds):
        np.testing.assert_allclose(a.probabilities, grounder.ground(image, cloud).probabilities, rtol=1e-5, atol=1e-6)
        assert a.photo_classes == first.photo_classes


def test_iag_infer_prints_the_cloud_the_photo_and_both(photo_model, tmp_path, capsys):
    from iag.cli.infer import main
    from test_object_gate import bundled_bag_arguments

    code = main(bundled_bag_arguments(photo_model, tmp_path))
    assert code == 0, capsys.readouterr().err
    lines = capsys.readouterr().out.splitlines()
    starts = ("object head (the cloud alone): ", "the photo's object box (ImageNet classifier): ", "both together: ")
    at = [next(i for i, line in enumerate(lines) if line.startswith(start)) for start in starts]
    assert at == [at[0], at[0] + 1, at[0] + 2] and lines[at[2] + 1] == "top 3 affordances:"


@needs_weights
def test_the_imagenet_classifier_loads_from_the_package_onto_its_own_trunk(tmp_path):
    model = IAG(IAGConfig(photo_object=True, **LITE))
    load_image_weights(model, "imagenet")
    load_imagenet_classifier(model)
    state = torch.load(pretrained_trunk_file("efficientnet_lite0"), map_location="cpu", weights_only=True)
    trunk = model.img_encoder.model.state_dict()
    assert set(trunk) == set(state)  # every key matched
    for key, value in state.items():
        assert torch.equal(trunk[key], value), key
    # A trunk that is not the file's: its classifier would read other features.
    other = IAG(IAGConfig(photo_object=True, **LITE))
    with pytest.raises(CheckpointError, match="trunk is not the one in the file") as caught:
        load_imagenet_classifier(other)
    assert str(pretrained_trunk_file("efficientnet_lite0")) in str(caught.value)
    # A foreign file and a damaged one, each named.
    foreign = tmp_path / "foreign.pt"
    torch.save({"conv.weight": torch.zeros(3, 3)}, foreign)
    with pytest.raises(CheckpointError, match="foreign.pt.*does not fit the efficientnet_lite0 trunk"):
        load_imagenet_classifier(model, str(foreign))
    damaged = tmp_path / "damaged.pt"
    damaged.write_bytes(pretrained_trunk_file("efficientnet_lite0").read_bytes()[:5000])
    with pytest.raises(CheckpointError, match="damaged.pt"):
        load_imagenet_classifier(model, str(damaged))
    with pytest.raises(InputError, match="no such file"):
        load_imagenet_classifier(model, str(tmp_path / "absent.pt"))


@pytest.mark.parametrize("backbone", ["resnet18", "mobilenet_v3_small", "efficientnet_lite0"])
def test_the_trunks_imagenet_logits_are_its_own_classifiers(backbone):
    """ImageEncoder.imagenet_logits (the folded trunk, pooled, the classifier) equals the trunk module's own forward."""
    from iag.network.image_encoder import ImageEncoder

    torch.manual_seed(5)
    encoder = ImageEncoder(backbone, 64).eval()
    with torch.no_grad():  # statistics away from the identity, so that folding them is not trivial
        for module in encoder.model.modules():
            if isinstance(module, torch.nn.BatchNorm2d):
                module.running_mean.uniform_(-0.2, 0.2)
                module.running_var.uniform_(0.5, 1.5)
    x = torch.randn(2, 3, 224, 224, generator=torch.Generator().manual_seed(6))
    with torch.no_grad():
        expected = encoder.model(x)
    got = encoder.imagenet_logits(x)
    torch.testing.assert_close(got, expected, rtol=1e-3, atol=1e-3 * float(expected.abs().max()))


def test_the_bundled_model_reads_a_photographed_cup_as_a_mug():
    """A real photograph (scikit-image's coffee cup, public domain) read by the bundled model's photo reading:
    the cup is a Mug, without the cloud."""
    skimage_data = pytest.importorskip("skimage.data", reason="scikit-image provides the test photo")
    from pathlib import Path

    model = load_model(Path(__file__).resolve().parents[1] / "assets" / "demo_model.pt")
    assert model.config.photo_object
    grounder = iag.Grounder(model)
    photo = Image.fromarray(skimage_data.coffee()).convert("RGB")
    image = grounder.prepare_image(photo, f"0,0,{photo.width},{photo.height}")
    with torch.no_grad():
        reading = torch.softmax(model.classify_photo(image.tensor[None], image.obj_box[None], torch.tensor([image.aspect]))[0], 0)
    assert OBJECTS[int(reading.argmax())] == "Mug"
    assert float(reading[OBJECTS.index("Mug")]) > 2 * float(torch.sort(reading, descending=True).values[1])


def _train_config(tmp_path, **changes):
    from iag.train import TrainConfig

    settings = dict(data=str(tmp_path), out=str(tmp_path / "run"), epochs=2, image_backbone="efficientnet_lite0", dim=64,
                    point_width=0.125, group_scale=0.25, object_gate=True)
    config = TrainConfig(**{**settings, **changes})
    config.validate()
    return config


def test_training_with_the_photo_needs_the_gate_and_a_frozen_trunk(tmp_path):
    with pytest.raises(InputError, match="photo_object"):
        _train_config(tmp_path, object_gate=False, photo_object=True)
    with pytest.raises(InputError, match="photo_object: True, expected false unless the trunk stays frozen"):
        _train_config(tmp_path, photo_object=True, freeze_trunk_epochs=1)
    assert _train_config(tmp_path, photo_object=True, gate_only=True).model_config().photo_object
    assert _train_config(tmp_path, photo_object=True, freeze_trunk_epochs=2).model_config().photo_object


@needs_weights
def test_build_model_loads_the_classifier_and_init_may_add_or_drop_the_photo(photo_model, tmp_path):
    from iag.train import build_model

    model = build_model(_train_config(tmp_path, photo_object=True, gate_only=True, image_weights="imagenet"))
    state = torch.load(pretrained_trunk_file("efficientnet_lite0"), map_location="cpu", weights_only=True)
    assert model.config.photo_object and torch.equal(model.img_encoder.model._fc.weight, state["_fc.weight"])
    # From a checkpoint with the photo's reading into a run without it, and back: every weight loads.
    with_photo = tmp_path / "with_photo.pt"
    save_checkpoint(with_photo, photo_model)
    plain = build_model(_train_config(tmp_path, gate_only=True, init=str(with_photo)))
    assert not plain.config.photo_object
    assert all(torch.equal(v, photo_model.state_dict()[k]) for k, v in plain.state_dict().items())
    without = tmp_path / "without.pt"
    save_checkpoint(without, plain)
    again = build_model(_train_config(tmp_path, gate_only=True, photo_object=True, init=str(without)))
    assert again.config.photo_object
    assert all(torch.equal(v, photo_model.state_dict()[k]) for k, v in again.state_dict().items())


def test_the_dataset_and_the_grounder_read_the_photo_alike():
    """iag-eval's path (PiadDataset items, their image_aspect, the model's forward) and the explorer's (the Grounder
    on the image file and its LabelMe boxes) read the same photo reading and gate on the bundled renders, which are
    not square."""
    from pathlib import Path

    from iag.data.piad_dataset import PiadDataset
    from iag.data.collate import collate
    from iag.data.io import load_image, read_labelme_boxes

    root = Path(__file__).resolve().parents[1] / "assets"
    model = load_model(root / "demo_model.pt")
    grounder = iag.Grounder(model)
    # The bundled model reads the body too (where mediapipe is installed): the dataset gives its feature.
    data = PiadDataset(root / "synthpiad", "Seen", "test", augment=False, body=model.config.body_cue)
    items = [data[i] for i in range(0, len(data), len(data) // 3)][:3]
    aspects = [float(item["image_aspect"]) for item in items]
    assert min(abs(a - 1) for a in aspects) > 0.02  # the case the aspect is for
    batch = collate(items)
    with torch.no_grad():
        out = model(batch["img"], batch["points"][:, 0], batch["sub_box"], batch["obj_box"], batch["image_aspect"],
                    batch.get("body"))
    for b, item in enumerate(items):
        picture = load_image(item["image_path"])
        assert aspects[b] == pytest.approx(picture.width / picture.height, rel=1e-6)
        image = grounder.prepare_image(picture, read_labelme_boxes(item["box_path"]))
        result = grounder.ground(image, grounder.prepare_cloud(item["points"][0].numpy().T))
        photo = torch.softmax(out.photo_object_logits[b], 0)
        best = torch.argsort(photo, descending=True)[:3]
        assert [name for name, _ in result.photo_classes] == [OBJECTS[int(k)] for k in best]
        np.testing.assert_allclose([share for _, share in result.photo_classes], photo[best].numpy(), rtol=1e-4)
        np.testing.assert_allclose(result.probabilities, torch.softmax(out.logits[b], 0).numpy(), rtol=1e-3, atol=1e-5)


def test_training_reads_each_photo_in_its_own_proportions(photo_model):
    """train_step passes a batch's image_aspect to the photo's reading, each item's for each of its pairs; a batch
    without one (a hand-made batch) reads its photos as square."""
    import copy

    from iag.train import set_trunk_frozen, train_step

    model = copy.deepcopy(photo_model).train()
    set_trunk_frozen(model, True)
    seen = []
    reading = model.classify_photo
    model.classify_photo = lambda img, box, aspect=None: seen.append(aspect) or reading(img, box, aspect)
    g = torch.Generator().manual_seed(5)
    batch = dict(img=torch.randn(2, 3, 224, 224, generator=g), points=torch.randn(2, 2, 3, 512, generator=g),
                 labels=torch.rand(2, 2, 512, generator=g), sub_box=torch.tensor([[10.0, 10, 100, 120]] * 2),
                 obj_box=torch.tensor([[60.0, 50, 200, 210]] * 2), affordance=torch.tensor([0, 3]),
                 object_class=["Bag", "Chair"], image_aspect=torch.tensor([0.5, 1.5]))
    optimizer = torch.optim.SGD([p for p in model.parameters() if p.requires_grad], lr=0.0)
    train_step(model, optimizer, batch)
    torch.testing.assert_close(seen[-1], torch.tensor([0.5, 0.5, 1.5, 1.5]))
    train_step(model, optimizer, {k: v for k, v in batch.items() if k != "image_aspect"})
    assert seen[-1] is None


def test_the_crop_the_photo_reading_sees_as_pixels():
    """photo_crop_pixels: a 100x100 green square in a 400x200 grey photo, boxed exactly: the crop shows it in
    its own proportions, 100 / 110 of the crop's side, ringed by the grey photo; tensor_to_pixels undoes
    image_to_tensor."""
    from iag.inference import photo_crop_pixels
    from iag.data.io import image_to_tensor, tensor_to_pixels

    photo = np.full((200, 400, 3), 128, dtype=np.uint8)
    photo[50:150, 150:250] = (0, 200, 0)
    image = iag.Grounder.prepare_tensor(image_to_tensor(Image.fromarray(photo)), (400, 200), "150,50,250,150")
    crop = photo_crop_pixels(image).astype(int)
    assert crop.shape == (224, 224, 3)
    green, grey = np.array([0, 200, 0]), np.array([128, 128, 128])
    inside = crop[24:200, 24:200].reshape(-1, 3)
    assert np.abs(inside - green).max(axis=1).mean() < 12
    edge = 224 * 5 / 110  # the grey ring's width
    for ring in (crop[:int(edge) - 3], crop[-int(edge) + 3:], crop[:, :int(edge) - 3], crop[:, -int(edge) + 3:]):
        assert np.abs(ring.reshape(-1, 3) - grey).max(axis=1).mean() < 12
    square = np.random.default_rng(0).integers(0, 256, (224, 224, 3), dtype=np.uint8)
    assert np.abs(tensor_to_pixels(image_to_tensor(Image.fromarray(square))).astype(int) - square).max() <= 1
    with pytest.raises(InputError, match="PreparedImage"):
        photo_crop_pixels(square)


