"""PointCloud-C's seven corruptions at five levels, the PIAD-C suite, its command line and the PIAD-C pickle reader."""

from __future__ import annotations

import json
import math
import pickle
from pathlib import Path

import numpy as np
import pytest

from iag.data.corrupt import CORRUPTIONS, Corrupted, corrupt, corruption_rng, labels_after, parse_corruption
from iag.data.corrupt_pointcloud_c import LEVELS, POINTCLOUD_C
from iag.errors import FileFormatError, InputError

from conftest import REPO
DATA = REPO / "assets" / "synthpiad"
MODEL = REPO / "assets" / "demo_model.pt"

# PointCloud-C's parameters, restated from its build/corrupt_utils.py (not imported from the code under test).
SCALE = [1.6, 1.7, 1.8, 1.9, 2.0]
SIGMA = [0.01, 0.02, 0.03, 0.04, 0.05]
ANGLE_DEG = [6.0, 12.0, 18.0, 24.0, 30.0]
DROP_SHARE = [0.25, 0.375, 0.5, 0.625, 0.75]
LOCAL_COUNT = [100, 200, 300, 400, 500]
GLOBAL_ADD = [10, 20, 30, 40, 50]


def unit_cloud(n=2048, seed=0):
    """A PIAD-normalised cloud: mean zero, largest norm one."""
    rng = np.random.default_rng(seed)
    points = rng.standard_normal((n, 3)) * [1.0, 0.5, 0.3]
    points -= points.mean(0)
    return points / np.linalg.norm(points, axis=1).max()


def euler_angles(r):
    """(x, y, z) angles of ``R = Rz @ Ry @ Rx``."""
    return np.array([math.atan2(r[2, 1], r[2, 2]), -math.asin(np.clip(r[2, 0], -1, 1)), math.atan2(r[1, 0], r[0, 0])])


def test_the_seven_are_offered_with_the_four_of_our_own():
    assert POINTCLOUD_C == ("scale", "jitter", "rotate", "dropout_global", "dropout_local", "add_global", "add_local")
    assert LEVELS == (0, 1, 2, 3, 4)
    assert set(CORRUPTIONS) == set(POINTCLOUD_C) | {"rotate_so3", "partial", "jitter_relative", "dropout"}


@pytest.mark.parametrize("level", LEVELS)
def test_scale_factors_within_bounds_and_renormalised(level):
    points = unit_cloud()
    centred = points - points.mean(0)
    ratios = []
    for seed in range(40):
        out, index = corrupt(points, "scale", level, seed)
        np.testing.assert_array_equal(index, np.arange(len(points)))
        np.testing.assert_allclose(out.mean(0), 0, atol=1e-12)
        assert np.linalg.norm(out, axis=1).max() == pytest.approx(1.0, abs=1e-12)
        # out = centred * f / r: recover f / r per axis by least squares, then f up to the common 1 / r.
        g = (out * centred).sum(0) / (centred * centred).sum(0)
        np.testing.assert_allclose(out, centred * g, atol=1e-12)
        ratios.append(g.max() / g.min())  # g = f / r: the ratio of two factors is that of f
    s = SCALE[level]
    # Any two of the three factors in [1/s, s] are at most s^2 apart; 40 draws come near it.
    assert max(ratios) <= s * s + 1e-9
    assert max(ratios) > 0.6 * s * s


@pytest.mark.parametrize("level", LEVELS)
def test_jitter_is_unclipped_gaussian_of_the_level_sigma(level):
    points = unit_cloud()
    out, index = corrupt(points, "jitter", level, corruption_rng(0, level))
    np.testing.assert_array_equal(index, np.arange(len(points)))
    noise = (out - points).ravel()
    sigma = SIGMA[level]
    assert noise.std() == pytest.approx(sigma, rel=0.04)
    assert abs(noise.mean()) < 4 * sigma / math.sqrt(noise.size)
    assert np.abs(noise).max() > 3.2 * sigma  # not clipped near 3 sigma, as our own jitter_relative is at 5
    kurtosis = np.mean(((noise - noise.mean()) / noise.std()) ** 4)
    assert kurtosis == pytest.approx(3.0, abs=0.25)


@pytest.mark.parametrize("level", LEVELS)
def test_rotate_euler_angles_within_the_level_bound(level):
    points = unit_cloud()
    limit = math.radians(ANGLE_DEG[level])
    largest = 0.0
    for seed in range(30):
        out, index = corrupt(points, "rotate", level, seed)
        np.testing.assert_array_equal(index, np.arange(len(points)))
        r, *_ = np.linalg.lstsq(points, out, rcond=None)  # out = points @ R
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-10)
        assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-10)
        angles = euler_angles(r)
        assert np.abs(angles).max() <= limit + 1e-9
        largest = max(largest, np.abs(angles).max())
    assert largest > 0.85 * limit  # 90 uniform angles in [-a, a] reach 0.85 a


@pytest.mark.parametrize("level", LEVELS)
def test_dropout_global_keeps_the_level_share(level):
    points = unit_cloud()
    out, index = corrupt(points, "dropout_global", level, 3)
    assert len(out) == int(2048 * (1 - DROP_SHARE[level])) == [1536, 1280, 1024, 768, 512][level]
    assert len(np.unique(index)) == len(index) and index.min() >= 0
    np.testing.assert_array_equal(out, points[index])
    assert not np.array_equal(index, np.sort(index))  # in random order, as PointCloud-C shuffles


def independent_dropout_local(points, level, rng):
    """PointCloud-C's dropout_local written plainly with the same draws: sets and full sorts."""
    clusters = int(rng.integers(1, 8))
    assignment = rng.integers(clusters, size=LOCAL_COUNT[level])
    sizes = [int(np.sum(assignment == c)) for c in range(clusters)]
    remaining = list(range(len(points)))
    for size in sizes:
        centre = points[remaining[int(rng.integers(len(remaining)))]]
        by_distance = sorted(remaining, key=lambda i: float(np.sum((points[i] - centre) ** 2)))
        remaining = [i for i in remaining if i not in set(by_distance[:size])]
    return set(remaining), sizes


@pytest.mark.parametrize("level", LEVELS)
def test_dropout_local_removes_the_level_count_in_clusters(level):
    points = unit_cloud(1024, seed=level)
    out, index = corrupt(points, "dropout_local", level, corruption_rng(1, level))
    assert len(out) == 1024 - LOCAL_COUNT[level]
    assert len(np.unique(index)) == len(index) and index.min() >= 0
    np.testing.assert_array_equal(out, points[index])
    kept, sizes = independent_dropout_local(points, level, corruption_rng(1, level))
    assert 1 <= len(sizes) <= 7 and sum(sizes) == LOCAL_COUNT[level]
    assert set(index.tolist()) == kept
    # Local: the removed points are far closer together than as many random ones.
    removed = np.setdiff1d(np.arange(1024), index)
    spread = np.linalg.norm(points[removed] - points[removed].mean(0), axis=1).mean()
    if len(sizes) == 1:
        assert spread < 0.6 * np.linalg.norm(points - points.mean(0), axis=1).mean()


@pytest.mark.parametrize("level", LEVELS)
def test_add_global_appends_the_level_count_inside_the_unit_ball(level):
    points = unit_cloud()
    out, index = corrupt(points, "add_global", level, 5)
    n_add = GLOBAL_ADD[level]
    assert len(out) == 2048 + n_add
    np.testing.assert_array_equal(out[:2048], points)
    np.testing.assert_array_equal(index[:2048], np.arange(2048))
    assert (index[2048:] == -1).all()
    assert np.linalg.norm(out[2048:], axis=1).max() <= 1.0


def test_add_global_points_are_uniform_in_the_ball():
    radii = np.concatenate([np.linalg.norm(corrupt(unit_cloud(64), "add_global", 4, s).points[64:], axis=1) for s in range(60)])
    # Uniform in the ball: r^3 uniform on [0, 1] (3000 draws).
    cubes = np.sort(radii ** 3)
    assert np.abs(cubes - (np.arange(1, len(cubes) + 1) / len(cubes))).max() < 0.035


def independent_add_local(points, level, rng):
    shuffle = rng.permutation(len(points))
    clusters = int(rng.integers(1, 8))
    assignment = rng.integers(clusters, size=LOCAL_COUNT[level])
    added = []
    for c in range(clusters):
        size = int(np.sum(assignment == c))
        sigma = rng.uniform(0.075, 0.125)
        for p in points[shuffle[c]] + sigma * rng.standard_normal((size, 3)):
            r2 = float(p @ p)
            added.append(p / r2 if r2 > 1 else p)
    return shuffle, np.array(added), clusters


@pytest.mark.parametrize("level", LEVELS)
def test_add_local_appends_the_level_count_in_clusters(level):
    points = unit_cloud()
    out, index = corrupt(points, "add_local", level, corruption_rng(2, level))
    assert len(out) == 2048 + LOCAL_COUNT[level]
    shuffle, added, clusters = independent_add_local(points, level, corruption_rng(2, level))
    np.testing.assert_array_equal(index[:2048], shuffle)
    np.testing.assert_array_equal(out[:2048], points[shuffle])
    assert (index[2048:] == -1).all()
    np.testing.assert_allclose(out[2048:], added, atol=1e-12)
    assert np.linalg.norm(out[2048:], axis=1).max() <= 1.0 + 1e-12
    # Every added point inside the unit sphere is near one of the <= 7 centres (5 sigma of 0.125).
    centres = points[shuffle[:clusters]]
    inside = np.linalg.norm(out[2048:], axis=1) < 0.99
    nearest = np.linalg.norm(out[2048:][inside][:, None] - centres[None], axis=2).min(1)
    assert nearest.max() < 5 * 0.125 * math.sqrt(3)


@pytest.mark.parametrize("kind", POINTCLOUD_C)
def test_deterministic_for_a_seed(kind):
    points = unit_cloud(1024)
    for level in LEVELS:
        a = corrupt(points, kind, level, corruption_rng(7, 3))
        b = corrupt(points, kind, level, corruption_rng(7, 3))
        c = corrupt(points, kind, level, corruption_rng(8, 3))
        assert isinstance(a, Corrupted)
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.index, b.index)
        assert not (np.array_equal(a.index, c.index) and np.array_equal(a.points, c.points))


def test_labels_after_drops_with_points_and_gives_added_points_zero():
    labels = np.linspace(0.1, 1.0, 10)
    index = np.array([3, 0, 9, -1, -1, 5])
    np.testing.assert_allclose(labels_after(labels, index), [labels[3], labels[0], labels[9], 0, 0, labels[5]])
    columns = np.stack([labels, 1 - labels], axis=1)
    np.testing.assert_allclose(labels_after(columns, index)[3:5], 0)
    np.testing.assert_allclose(labels_after(columns, index)[0], columns[3])


@pytest.mark.parametrize(
    "text, expected",
    [("scale:0", ("scale", 0)), ("Add_Local:4", ("add_local", 4)), ("rotate:2.0", ("rotate", 2)), ("jitter", ("jitter", 2))],
)
def test_parse_pointcloud_c(text, expected):
    kind, level = parse_corruption(text)
    assert (kind, level) == expected and isinstance(level, int)


@pytest.mark.parametrize(
    "text, match",
    [
        ("scale:5", r"scale \(PointCloud-C\) expects an integer severity 0, 1, 2, 3, 4"),
        ("add_global:-1", "integer severity"),
        ("dropout_local:1.5", "integer severity"),
        ("rotate:0.5", "once called rotate is now rotate_so3"),
        ("jitter:0.01", "once called jitter is now jitter_relative"),
        ("add_locl:2", "unknown kind 'add_locl'"),
    ],
)
def test_parse_pointcloud_c_bad(text, match):
    with pytest.raises(InputError, match=match):
        parse_corruption(text)


def test_too_few_points_is_a_clear_error():
    with pytest.raises(InputError, match="removes 500 of 400 points"):
        corrupt(unit_cloud(400), "dropout_local", 4, 0)


# --------------------------------------------------------------------- data path, suite, command line


def slice_tree(root: Path, pairs: int) -> Path:
    """A PIAD tree whose Seen test lists are the first ``pairs`` lines of the bundled ones (absolute paths)."""
    seen = root / "Seen"
    seen.mkdir(parents=True)
    for name in ("Img", "Point", "Box"):
        for split in ("Test", "Train"):
            lines = (DATA / "Seen" / f"{name}_{split}.txt").read_text().split()
            lines = lines[:pairs] if split == "Test" else lines
            (seen / f"{name}_{split}.txt").write_text("".join(f"{DATA / line}\n" for line in lines))
    return root


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    return slice_tree(tmp_path_factory.mktemp("piad_c"), 3)


@pytest.fixture(scope="module")
def model():
    import iag

    return iag.load_model(MODEL)


def test_dataset_drops_labels_with_points_and_adds_zeros(tiny):
    from iag.data.piad_dataset import PiadDataset

    clean = PiadDataset(tiny, "Seen", "test")
    for kind, level in (("add_local", 4), ("dropout_local", 2), ("add_global", 0), ("dropout_global", 4)):
        view = PiadDataset(tiny, "Seen", "test", corruption=f"{kind}:{level}", corruption_seed=4)
        for i in range(len(clean)):
            truth = clean.item_clouds(i)["labels"][0].numpy()
            assert truth.max() > 0
            item = view[i]
            index = item["point_index"][0].numpy()
            labels = item["labels"][0].numpy()
            assert item["points"].shape[-1] == len(index) == 2048 + {"add_local": 500, "dropout_local": -300,
                                                                   "add_global": 10, "dropout_global": -1536}[kind]
            added = index < 0
            assert (labels[added] == 0).all()
            np.testing.assert_array_equal(labels[~added], truth[index[~added]])
            # The network gets a PIAD-normalised cloud.
            xyz = item["points"][0].numpy().T.astype(np.float64)
            assert np.linalg.norm(xyz - xyz.mean(0), axis=1).max() == pytest.approx(1.0, abs=1e-5)
            np.testing.assert_array_equal(view.item_clouds(i)["points"].numpy(), item["points"].numpy())


@pytest.mark.slow
def test_suite_entries_equal_single_runs_and_means_are_means(tiny, model):
    from iag.evaluation.corruption_suite import SuiteResult, drop_against_clean, evaluate_suite
    from iag.data.piad_dataset import PiadDataset
    from iag.evaluation.evaluate import evaluate

    dataset = PiadDataset(tiny, "Seen", "test")
    result = evaluate_suite(model, dataset, seed=1, batch_size=2, progress=False)
    assert result.kinds == POINTCLOUD_C and all(tuple(result.levels[k]) == LEVELS for k in POINTCLOUD_C)
    clean = evaluate(model, dataset, batch_size=2, progress=False).overall
    for name in ("AUC", "aIOU", "SIM", "MAE"):
        assert result.clean[name] == pytest.approx(clean[name], abs=1e-4)
    for kind, level in (("add_local", 3), ("scale", 0), ("dropout_global", 4)):
        single = evaluate(model, dataset, corruption=(kind, level), seed=1, batch_size=2, progress=False).overall
        for name in ("AUC", "aIOU", "SIM", "MAE"):
            assert result.levels[kind][level][name] == pytest.approx(single[name], abs=1e-4)
    document = json.loads(json.dumps(result.to_dict()))
    means = document["mean_over_levels"]
    for kind in POINTCLOUD_C:
        for name in ("SIM", "MAE"):
            assert means[kind][name] == pytest.approx(np.mean([document["levels"][kind][str(l)][name] for l in LEVELS]))
    assert document["mean_over_corruptions"]["SIM"] == pytest.approx(np.mean([means[k]["SIM"] for k in POINTCLOUD_C]))
    drops = drop_against_clean(document)
    assert drops["scale:2"]["AUC"] == pytest.approx(result.clean["AUC"] - result.levels["scale"][2]["AUC"])
    assert drops["add_local"]["MAE"] == pytest.approx(means["add_local"]["MAE"] - result.clean["MAE"])
    assert len([k for k in drops if ":" in k]) == 35
    assert SuiteResult.from_dict(document).mean_over_corruptions() == pytest.approx(result.mean_over_corruptions(), nan_ok=True)


def test_drop_against_clean_known_values():
    from iag.evaluation.corruption_suite import SuiteResult, drop_against_clean

    clean = {"AUC": 90.0, "aIOU": 50.0, "SIM": 0.7, "MAE": 0.1}
    levels = {"scale": {0: {"AUC": 80.0, "aIOU": 40.0, "SIM": 0.6, "MAE": 0.2}, 1: {"AUC": 70.0, "aIOU": 30.0, "SIM": 0.5, "MAE": 0.3}}}
    drops = drop_against_clean(SuiteResult("pointcloud-c", clean, levels))
    assert drops["scale:0"] == pytest.approx({"AUC": 10.0, "aIOU": 10.0, "SIM": 0.1, "MAE": 0.1})
    assert drops["scale"] == pytest.approx({"AUC": 15.0, "aIOU": 15.0, "SIM": 0.15, "MAE": 0.15})
    assert drops["mean"] == drops["scale"]
    with pytest.raises(InputError, match="not a robustness suite result"):
        drop_against_clean({"suite": "x"})


def run_cli(*args):
    from iag.cli.eval import main

    return main([str(a) for a in args])


@pytest.mark.slow
def test_cli_suite_end_to_end(tiny, tmp_path, capsys):
    out = tmp_path / "piad_c.json"
    code = run_cli("--data", tiny, "--setting", "Seen", "--checkpoint", MODEL, "--corrupt-suite", "pointcloud-c",
                   "--out", out, "--device", "cpu", "--no-progress", "--batch-size", "3")
    printed = capsys.readouterr().out
    assert code == 0
    document = json.loads(out.read_text())
    assert document["suite"] == "pointcloud-c" and document["eval"]["conditions"] == 35
    assert document["clean"]["pairs"] == 3
    assert {k: len(v) for k, v in document["levels"].items()} == {k: 5 for k in POINTCLOUD_C}
    assert set(document["mean_over_levels"]) == set(POINTCLOUD_C)
    assert set(document["mean_over_corruptions"]) == {"AUC", "aIOU", "SIM", "MAE"}
    # The long CSV: clean, 7 x (5 levels + mean), the overall mean.
    rows = (tmp_path / "piad_c_robustness.csv").read_text().splitlines()
    assert rows[0] == "corruption,level,AUC,aIOU,SIM,MAE,pairs,defined_pairs"
    assert len(rows) == 1 + 1 + 7 * 6 + 1
    assert rows[1].startswith("clean,,") and rows[-1].startswith("mean,mean,")
    sim = float(rows[-1].split(",")[4])
    assert sim == pytest.approx(document["mean_over_corruptions"]["SIM"])
    table = (tmp_path / "piad_c_table.csv").read_text().splitlines()
    assert table[0] == "metric,clean," + ",".join(POINTCLOUD_C) + ",mean"
    assert [line.split(",")[0] for line in table[1:]] == ["AUC", "aIOU", "SIM", "MAE"]
    assert "dropout_global" in printed and "level 4" in printed and "wrote" in printed


def test_cli_single_pointcloud_c_corruption(tiny, tmp_path):
    out = tmp_path / "one.json"
    assert run_cli("--data", tiny, "--setting", "Seen", "--checkpoint", MODEL, "--corrupt", "add_global:1",
                   "--out", out, "--device", "cpu", "--no-progress", "--save-predictions") == 0
    document = json.loads(out.read_text())
    assert document["eval"]["corruption"] == {"kind": "add_global", "level": 1}
    saved = np.load(tmp_path / "one_predictions.npz")
    assert saved["heatmaps"].shape == (3, 2068)
    assert (saved["labels"][saved["point_index"] < 0] == 0).all() and (saved["point_index"] < 0).sum() == 3 * 20


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--corrupt", "scale:7"], "integer severity 0, 1, 2, 3, 4"),
        (["--corrupt", "smear:1"], "unknown kind 'smear'"),
        (["--corrupt", "rotate:0.3"], "rotate_so3"),
        (["--corrupt-suite", "modelnet-c"], "invalid choice"),
        (["--corrupt-suite", "pointcloud-c", "--corrupt", "scale:1"], "not allowed with"),
        (["--corrupt-suite", "pointcloud-c", "--save-predictions"], "not available with --corrupt-suite"),
    ],
)
def test_cli_bad_specs(tiny, tmp_path, capsys, extra, message):
    args = ["--data", tiny, "--setting", "Seen", "--checkpoint", MODEL, "--out", tmp_path / "r.json", "--no-progress", *extra]
    try:
        code = run_cli(*args)
    except SystemExit as exc:  # argparse's own usage errors
        code = exc.code
    assert code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "r.json").exists()


# --------------------------------------------------------------------- PIAD-C pickles


class _Hostile:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        import os

        return (os.system, (f"touch {self.marker}",))


def test_hostile_pickle_is_refused_without_running_its_code(tmp_path):
    from iag.data.piad_c import load_restricted_pickle, read_piad_c_file

    marker = tmp_path / "ran"
    path = tmp_path / "scale_0.pkl"
    path.write_bytes(pickle.dumps([{"point": np.zeros((4, 3)), "payload": _Hostile(marker)}]))
    # The control: the payload is real, a plain load runs it.
    control = tmp_path / "control"
    pickle.loads(pickle.dumps(_Hostile(control)))
    assert control.exists()
    with pytest.raises(FileFormatError, match=r"scale_0.pkl: refused: the pickle asks for (posix|os|nt)\.system"):
        load_restricted_pickle(path)
    assert not marker.exists()
    with pytest.raises(FileFormatError, match="refused"):
        read_piad_c_file(path)
    assert not marker.exists()
    # Other ways in: a builtin that evaluates text, and an object array of a class.
    path.write_bytes(pickle.dumps(eval))
    with pytest.raises(FileFormatError, match="builtins.eval"):
        load_restricted_pickle(path)
    path.write_bytes(pickle.dumps(np.array([Path("x")], dtype=object)))
    with pytest.raises(FileFormatError, match="refused"):
        load_restricted_pickle(path)
    path.write_bytes(pickle.dumps(np.array(["a", 1], dtype=object)))
    with pytest.raises(FileFormatError, match="holds Python objects"):
        load_restricted_pickle(path)
    path.write_bytes(b"not a pickle")
    with pytest.raises(FileFormatError, match="not a readable pickle"):
        load_restricted_pickle(path)
    with pytest.raises(FileFormatError, match="no such file"):
        load_restricted_pickle(tmp_path / "missing.pkl")


def test_piad_c_records_of_arrays_and_plain_containers_load(tmp_path):
    from iag.data.piad_c import load_restricted_pickle, read_piad_c_file

    rng = np.random.default_rng(0)
    records = [{"point": rng.standard_normal((2058, 3)).astype(np.float32), "mask": rng.random(2058),
                "class": "Mug", "affordance": "grasp", "extra": {np.float64(1.5), (1, "a")}} for _ in range(3)]
    path = tmp_path / "add_global_0.pkl"
    for protocol in (2, pickle.HIGHEST_PROTOCOL):
        path.write_bytes(pickle.dumps(records, protocol=protocol))
        loaded = load_restricted_pickle(path)
        np.testing.assert_array_equal(loaded[1]["point"], records[1]["point"])
        read = read_piad_c_file(path)
        assert len(read) == 3 and read[0].object_class == "Mug" and read[0].points.shape == (2058, 3)
        np.testing.assert_allclose(read[2].mask, records[2]["mask"].astype(np.float32))
    path.write_bytes(pickle.dumps([{"point": np.zeros((5, 3)), "mask": np.zeros(4), "class": "Mug", "affordance": "grasp"}]))
    with pytest.raises(FileFormatError, match="record 0: mask must be numeric with one value per point"):
        read_piad_c_file(path)


# --------------------------------------------------------------------- the explorer's robustness view


def test_robustness_study_offers_a_kind_at_its_five_levels(model):
    from iag.evaluation import studies
    from iag.data.io import read_piad_points

    seen = DATA / "Seen"
    image = seen / "Img/Test/Vase/wrapgrasp/Img_Test_Vase_wrapgrasp_1.jpg"
    boxes = seen / "Box/Test/Vase/wrapgrasp/Img_Test_Vase_wrapgrasp_1.json"
    cloud = seen / "Point/Test/Vase/Point_Test_Vase_1.txt"
    truth = read_piad_points(cloud).labels[:, 7]  # wrapgrasp's column
    assert truth.max() > 0
    cells = studies.robustness(model, image, boxes, cloud, ("add_local",), {"add_local": LEVELS}, seed=5)
    assert [c.name for c in cells] == ["clean"] + [f"add_local {level}" for level in LEVELS]
    for j, cell in enumerate(cells[1:]):
        raw = np.asarray(cells[0].points, dtype=np.float64)
        centre = raw.mean(0)
        radius = np.linalg.norm(raw - centre, axis=1).max()
        expected = corrupt((raw - centre) / radius, "add_local", j, corruption_rng(5, j))
        # The study keeps the cloud's own frame: corrupted in the unit sphere, mapped back.
        np.testing.assert_allclose(cell.points, expected.points * radius + centre, atol=1e-5)
        assert len(cell.points) == len(cell.heatmap) == 2048 + LOCAL_COUNT[j]
        np.testing.assert_array_equal(cell.point_index, expected.index)
        added = cell.point_index < 0
        assert added.sum() == LOCAL_COUNT[j]
        assert (cell.ground_truth[added] == 0).all()
        np.testing.assert_allclose(cell.ground_truth[~added], truth[cell.point_index[~added]])
        assert np.isfinite(cell.metrics["SIM"])


def test_robustness_panel_levels_cover_every_kind():
    from explorer.panels.robustness import _HINTS, LEVEL_RANGES

    assert set(LEVEL_RANGES) == set(CORRUPTIONS) == set(_HINTS)
    for kind in POINTCLOUD_C:
        assert LEVEL_RANGES[kind] == (0.0, 4.0, 1.0)
