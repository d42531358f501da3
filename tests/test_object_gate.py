"""The object gate (IAGConfig.object_gate): an object head on the cloud alone, and the affordances read
among what the class it names affords."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

import iag
from iag.affordances import object_mask, top1_in_object
from iag.network.checkpoint import load_model, save_checkpoint
from iag.constants import AFFORDANCES, OBJECT_AFFORDANCES, OBJECT_INDEX, OBJECTS
from iag.errors import InputError
from iag.network.model import IAG, IAGConfig

LIGHT = dict(image_backbone="mobilenet_v3_small", dim=64, point_width=0.125, group_scale=0.25)


@pytest.fixture(scope="module")
def gated() -> IAG:
    torch.manual_seed(0)
    model = IAG(IAGConfig(object_gate=True, **LIGHT))
    with torch.no_grad():  # batch-norm statistics away from the identity, so that eval mode is not trivial
        bn = model.object_head[1]
        bn.running_mean.uniform_(-0.5, 0.5)
        bn.running_var.uniform_(0.5, 2.0)
    return model.eval()


def inputs(batch: int = 2, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    img = torch.randn(batch, 3, 224, 224, generator=g)
    points = torch.randn(batch, 3, 512, generator=g)
    box = torch.tensor([[20.0, 30.0, 150.0, 200.0]] * batch)
    return img, points, box


def gate_by_hand(logits: np.ndarray, object_logits: np.ndarray) -> np.ndarray:
    """sum over classes c of p(c) times the softmax over c's affordances, from the paper's table."""
    p_class = np.exp(object_logits - object_logits.max())
    p_class /= p_class.sum()
    out = np.zeros(len(AFFORDANCES))
    for c, name in enumerate(OBJECTS):
        index = [AFFORDANCES.index(a) for a in OBJECT_AFFORDANCES[name]]
        e = np.exp(logits[index] - logits[index].max())
        out[index] += p_class[c] * e / e.sum()
    return out


def test_the_gate_is_the_class_mixture_of_per_class_softmaxes(gated):
    g = torch.Generator().manual_seed(1)
    logits = 3 * torch.randn(5, 17, generator=g, dtype=torch.float64)
    object_logits = 4 * torch.randn(5, 23, generator=g, dtype=torch.float64)
    gated_logits = gated.gate(logits, object_logits)
    for row in range(5):
        expected = gate_by_hand(logits[row].numpy(), object_logits[row].numpy())
        np.testing.assert_allclose(gated_logits[row].exp().numpy(), expected, rtol=1e-9, atol=1e-12)
        # Read as logits, their softmax is the same distribution.
        np.testing.assert_allclose(torch.softmax(gated_logits[row], 0).numpy(), expected, rtol=1e-9, atol=1e-12)


def test_a_sure_object_head_gives_the_top1_among_its_class(gated):
    """With the object head sure of a class, the gated top-1 is the arg-max among that class's affordances,
    whatever the raw head prefers outside it."""
    g = torch.Generator().manual_seed(2)
    logits = torch.randn(len(OBJECTS), 17, generator=g)
    logits[:, AFFORDANCES.index("sit")] = 10.0  # the raw head's favourite, afforded by Bed and Chair only
    sure = torch.full((len(OBJECTS), len(OBJECTS)), -30.0)
    sure[range(len(OBJECTS)), range(len(OBJECTS))] = 30.0
    picked = [AFFORDANCES[int(k)] for k in gated.gate(logits, sure).argmax(1)]
    assert picked == top1_in_object(logits.numpy(), list(OBJECTS))
    assert picked[OBJECT_INDEX["Chair"]] == "sit" and picked[OBJECT_INDEX["Bag"]] != "sit"
    for name, affordance in zip(OBJECTS, picked):
        assert object_mask(name)[AFFORDANCES.index(affordance)]


def test_the_gate_is_finite_and_has_finite_gradients_at_extremes(gated):
    logits = torch.tensor([[80.0] + [-80.0] * 16], requires_grad=True)
    object_logits = torch.tensor([[-60.0] * 22 + [60.0]], requires_grad=True)
    out = gated.gate(logits, object_logits)
    assert torch.isfinite(out).all()
    out[0, AFFORDANCES.index("contain")].backward()
    assert torch.isfinite(logits.grad).all() and torch.isfinite(object_logits.grad).all()


def test_forward_gates_with_the_cloud_alone(gated):
    """The object logits depend on the cloud, not on the image; the heatmap is the ungated network's."""
    img, points, box = inputs()
    other_img, _, _ = inputs(seed=5)
    with torch.no_grad():
        out = gated(img, points, box, box)
        again = gated(other_img, points, box, box)
        raw = gated.decoder.cls_head  # the head's own logits come back through a hook
        kept = []
        hook = raw.register_forward_hook(lambda module, args, result: kept.append(result))
        gated(img, points, box, box)
        hook.remove()
    torch.testing.assert_close(out.object_logits, again.object_logits, rtol=0, atol=0)
    assert not torch.equal(out.logits, again.logits)  # the image still moves the affordances
    torch.testing.assert_close(out.logits, gated.gate(kept[0], out.object_logits))
    f_p = gated.encode_points(points).features()
    torch.testing.assert_close(out.object_logits, gated.classify_cloud(f_p))


def test_a_point_encoding_carries_the_object_logits(gated):
    """Re-grounding on a cached encoding, one cloud against many images, gives what the raw points give."""
    img, points, box = inputs(batch=3)
    with torch.no_grad():
        encoding = gated.encode_points(points[:1])
        cached = gated(img, encoding, box, box)
        raw = gated(img, points[:1].expand(3, -1, -1), box, box)
    torch.testing.assert_close(cached.logits, raw.logits, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(cached.object_logits, raw.object_logits, rtol=1e-5, atol=1e-5)


def test_the_published_network_has_no_object_head():
    published = IAG(IAGConfig())
    assert published.object_head is None
    assert not any(k.startswith("object_head.") for k in published.state_dict())
    assert "affords" not in published.state_dict()
    light = IAG(IAGConfig(object_gate=True, **LIGHT)).state_dict()
    plain = IAG(IAGConfig(**LIGHT)).state_dict()
    assert set(light) - set(plain) == {k for k in light if k.startswith("object_head.")} and set(plain) <= set(light)
    assert "affords" not in light  # the paper's table is not a weight
    with pytest.raises(InputError, match="no object head"):
        published.classify_cloud(torch.zeros(1, 512, 64))


def test_object_gate_must_be_a_bool():
    with pytest.raises(InputError, match="object_gate"):
        IAGConfig(object_gate="yes")
    assert IAGConfig.from_dict({"object_gate": True}).object_gate is True
    assert not IAGConfig(object_gate=True).is_published


def test_a_gated_checkpoint_round_trips(gated, tmp_path):
    path = tmp_path / "gated.pt"
    save_checkpoint(path, gated)
    loaded = load_model(path)
    assert loaded.config.object_gate and loaded.object_head is not None
    img, points, box = inputs()
    with torch.no_grad():
        a, b = gated(img, points, box, box), loaded(img, points, box, box)
    torch.testing.assert_close(a.logits, b.logits, rtol=0, atol=0)
    torch.testing.assert_close(a.object_logits, b.object_logits, rtol=0, atol=0)


def test_a_checkpoint_with_a_field_of_an_experiment_not_kept(gated, tmp_path):
    """A checkpoint saved while photo_views / object_temperature existed: at their "off" values it loads and grounds
    as one without them; at any other value it is refused, the field and the tag named."""
    from iag.errors import CheckpointError

    path = tmp_path / "gated.pt"
    save_checkpoint(path, gated)
    saved = torch.load(path, weights_only=True)
    img, points, box = inputs(seed=4)
    with torch.no_grad():
        expected = gated(img, points, box, box)
    saved["config"] = {**saved["config"], "photo_views": 1, "object_temperature": 1.0}
    torch.save(saved, tmp_path / "older.pt")
    older = load_model(tmp_path / "older.pt")
    assert older.config == gated.config
    with torch.no_grad():
        torch.testing.assert_close(older(img, points, box, box).logits, expected.logits, rtol=0, atol=0)
    for field, value in (("object_temperature", 0.683), ("photo_views", 4)):
        saved["config"] = {**gated.config.to_dict(), field: value}
        torch.save(saved, tmp_path / "other.pt")
        with pytest.raises(CheckpointError, match=f"{field} = {value}.*not kept.*experiments-archive"):
            load_model(tmp_path / "other.pt")


def test_the_grounder_reports_the_classes_the_object_head_reads(gated):
    grounder = iag.Grounder(gated, top_k=3)
    rng = np.random.default_rng(0)
    cloud = grounder.prepare_cloud(rng.normal(size=(600, 3)).astype(np.float32))
    from PIL import Image

    image = grounder.prepare_image(Image.fromarray(rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)), "10,10,100,90")
    result = grounder.ground(image, cloud)
    names = [name for name, _ in result.object_classes]
    assert len(names) == 3 and set(names) <= set(OBJECTS)
    shares = [p for _, p in result.object_classes]
    assert shares == sorted(shares, reverse=True) and 0 < sum(shares) <= 1 + 1e-6
    np.testing.assert_allclose(result.probabilities.sum(), 1.0, rtol=1e-5)
    # Given a class, the answer is the head's own logits among that class's affordances (the gate's q_c),
    # whatever the object head reads: computed here from a hook on the head.
    kept = []
    hook = gated.decoder.cls_head.register_forward_hook(lambda module, args, out: kept.append(out.detach()))
    again = grounder.ground(image, cloud)
    hook.remove()
    raw = kept[0][0].double()
    for name in ("Bag", "Chair", "Display"):
        own = [AFFORDANCES.index(a) for a in OBJECT_AFFORDANCES[name]]
        shares = torch.softmax(raw[own], 0)
        expected = sorted(((AFFORDANCES[own[i]], float(shares[i])) for i in range(len(own))), key=lambda t: -t[1])
        got = again.top_for(name)
        assert [n for n, _ in got] == [n for n, _ in expected]
        np.testing.assert_allclose([p for _, p in got], [p for _, p in expected], rtol=1e-5)
    plain = iag.Grounder(IAG(IAGConfig(**LIGHT)).eval())
    assert plain.ground(image, plain.prepare_cloud(cloud.points)).object_classes == ()
    with pytest.raises(InputError, match="without an object gate"):
        grounder.ground(image, plain.prepare_cloud(cloud.points))


def bundled_bag_arguments(model: IAG, tmp_path: Path) -> list[str]:
    """``iag-infer`` arguments grounding the bundled Seen test's first Bag grasp pair with ``model`` (saved in
    ``tmp_path``), the heatmap written to ``tmp_path / "bag.npz"``."""
    root = Path(__file__).resolve().parents[1] / "assets" / "synthpiad" / "Seen"
    image = sorted((root / "Img" / "Test" / "Bag" / "grasp").glob("*.jpg"))[0]
    boxes = root / "Box" / "Test" / "Bag" / "grasp" / f"{image.stem}.json"
    points = sorted((root / "Point" / "Test" / "Bag").glob("*.txt"))[0]
    checkpoint = tmp_path / "model.pt"
    save_checkpoint(checkpoint, model)
    return ["--checkpoint", str(checkpoint), "--image", str(image), "--boxes", str(boxes), "--points", str(points),
            "--out", str(tmp_path / "bag.npz")]


def test_iag_infer_prints_the_object_heads_classes_first(gated, tmp_path, capsys):
    from iag.cli.infer import main

    out = tmp_path / "bag.npz"
    code = main(bundled_bag_arguments(gated, tmp_path))
    assert code == 0, capsys.readouterr().err
    lines = capsys.readouterr().out.splitlines()
    heads = [i for i, line in enumerate(lines) if line.startswith("object head (the cloud alone): ")]
    assert len(heads) == 1 and lines[heads[0] + 1] == "top 3 affordances:"
    named = [part.rsplit(" ", 1) for part in lines[heads[0]].split(": ", 1)[1].split(";")[0].split(", ")]
    assert len(named) == 3 and all(name in OBJECTS for name, _ in named)
    # The printed classes are the softmax of the object head on the network's points, best first.
    data = np.load(out)
    np.testing.assert_allclose(np.exp(data["logits"]).sum(), 1.0, rtol=1e-5)  # gated: log-probabilities
    shares = [float(p) for _, p in named]
    assert shares == sorted(shares, reverse=True)


def test_iag_infer_asks_for_the_class_where_the_gate_is_unsure(gated, tmp_path, capsys):
    """A cloud of no class (a .npy) and a gate unsure of it: iag-infer says so and names --object; given the class,
    it ranks the class's affordances instead."""
    from iag.cli.infer import main
    from iag.inference import UNSURE_OBJECT
    from iag.data.io import read_piad_points

    arguments = bundled_bag_arguments(gated, tmp_path)
    at = arguments.index("--points") + 1
    plain = tmp_path / "bag.npy"
    np.save(plain, read_piad_points(arguments[at]).points)
    arguments[at] = str(plain)
    assert main(arguments) == 0
    lines = capsys.readouterr().out.splitlines()
    asks = [line for line in lines if line.startswith("the object gate is unsure what the object is (")]
    head = next(line for line in lines if line.startswith("object head (the cloud alone): "))
    name, share = head.split(": ", 1)[1].split(",")[0].rsplit(" ", 1)
    assert float(share) < UNSURE_OBJECT  # untrained: about 1 / 23 each
    assert len(asks) == 1 and asks[0].startswith(f"the object gate is unsure what the object is ({name} {share} at most)")
    assert "--object CLASS" in asks[0] and not any(line.startswith("among ") for line in lines)
    assert main([*arguments, "--object", "Bag"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert not any(line.startswith("the object gate is unsure") for line in lines)
    assert any(line.startswith("among a Bag's affordances (--object") for line in lines)


def test_evaluation_reports_the_object_heads_share(gated):
    """iag-eval's per-sample records name the class the object head reads; top1["object"] counts them right."""
    from iag.data.piad_dataset import PiadDataset
    from iag.evaluation.evaluate import evaluate

    dataset = PiadDataset(Path(__file__).resolve().parents[1] / "assets" / "synthpiad", "Seen", "test", augment=False)
    kept = []
    hook = gated.decoder.cls_head.register_forward_hook(lambda module, args, out: kept.append(out.detach()))
    result = evaluate(gated, dataset, indices=range(0, len(dataset), 9), progress=False)
    hook.remove()
    raw = torch.cat(kept).numpy()
    assert [s["predicted_in_object"] for s in result.samples] == top1_in_object(raw, [s["object"] for s in result.samples])
    assert all(s["predicted_object"] in OBJECTS for s in result.samples)
    right = np.mean([s["predicted_object"] == s["object"] for s in result.samples])
    assert result.top1["object"] == pytest.approx(right)
    assert result.top1_line().endswith(f"; the object head names the cloud's class in {100 * right:.2f}%")


def test_one_image_on_many_clouds_gates_each_by_its_own_cloud(gated):
    """ground_many_clouds joins the clouds' cached encodings, object logits too: each result is the one
    grounding that cloud alone gives."""
    from PIL import Image

    grounder = iag.Grounder(gated, top_k=3)
    rng = np.random.default_rng(4)
    clouds = [grounder.prepare_cloud(rng.normal(size=(700, 3)).astype(np.float32) * s) for s in (1.0, [1.0, 0.2, 1.0], [0.1, 1.0, 0.1])]
    image = grounder.prepare_image(Image.fromarray(rng.integers(0, 255, (100, 100, 3), dtype=np.uint8)), "5,5,90,90")
    together = grounder.ground_many_clouds(image, clouds)
    alone = [grounder.ground(image, cloud) for cloud in clouds]
    for a, b in zip(together, alone):
        np.testing.assert_allclose(a.probabilities, b.probabilities, rtol=1e-5, atol=1e-6)
        assert [n for n, _ in a.object_classes] == [n for n, _ in b.object_classes]
        np.testing.assert_allclose(a.head_probabilities, b.head_probabilities, rtol=1e-5, atol=1e-6)
    assert len({tuple(n for n, _ in r.object_classes) for r in together}) > 1 or not np.allclose(
        together[0].probabilities, together[1].probabilities)


