"""iag-eval end to end on a PIAD tree built from the real samples, corruptions and bad input."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from sklearn.metrics import roc_auc_score

import iag
from iag.cli.eval import main as eval_main
from iag.constants import AFFORDANCES, OBJECT_AFFORDANCES
from iag.data.piad_dataset import PiadDataset
from iag.evaluation.evaluate import evaluate
from iag.evaluation.eval_files import output_paths
from iag.evaluation.metrics import piad_metrics

from conftest import SAMPLES
PAIRS = {"Bag": ("Img_Test_Bag_lift_1", "Point_Test_Bag_1", "lift"), "Chair": ("Img_Test_Chair_sit_1", "Point_Test_Chair_1", "sit")}
SMALL = iag.IAGConfig(image_backbone="mobilenet_v3_small", dim=64, point_width=0.125, group_scale=0.25)
METRICS = ("AUC", "aIOU", "SIM", "MAE")

pytestmark = [pytest.mark.usefixtures("one_thread"), pytest.mark.skipif(not SAMPLES.is_dir(), reason=f"real PIAD samples not found at {SAMPLES}")]


@pytest.fixture(scope="module")
def tree(tmp_path_factory) -> Path:
    """root/Seen with the authors' layout and test lists: Bag, Chair, Bag (line 3 repeats line 1)."""
    root = tmp_path_factory.mktemp("piad") / "Data"
    lines = {"Img": [], "Box": [], "Point": []}
    for cls in ("Bag", "Chair", "Bag"):
        stem, cloud, affordance = PAIRS[cls]
        targets = {
            "Img": root / "Seen" / "Img" / "Test" / cls / affordance / f"{stem}.jpg",
            "Box": root / "Seen" / "Box" / "Test" / cls / affordance / f"{stem}.json",
            "Point": root / "Seen" / "Point" / "Test" / cls / f"{cloud}.txt",
        }
        sources = {"Img": f"{stem}.jpg", "Box": f"{stem}.json", "Point": f"{cloud}.txt"}
        for kind, target in targets.items():
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(SAMPLES / sources[kind], target)
            lines[kind].append(target.relative_to(root).as_posix())
    for kind, paths in lines.items():
        (root / "Seen" / f"{kind}_Test.txt").write_text("\n".join(paths) + "\n")
    return root


@pytest.fixture(scope="module")
def published_checkpoint(tmp_path_factory) -> Path:
    """The published architecture with fresh weights, in the authors' format (no 'config')."""
    torch.manual_seed(0)
    model = iag.IAG(iag.IAGConfig())
    path = tmp_path_factory.mktemp("ckpt") / "IAG_Seen.pt"
    torch.save({"model": model.state_dict(), "optimizer": {}, "Epoch": 79}, path)
    return path


@pytest.fixture(scope="module")
def small_checkpoint(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "small.pt"
    iag.save_checkpoint(path, iag.IAG(SMALL), epoch=3)
    return path


def raw_labels(cls: str) -> np.ndarray:
    """``[2048]`` the sample file's label column of the image's affordance, read independently."""
    _, cloud, affordance = PAIRS[cls]
    table = np.loadtxt(SAMPLES / f"{cloud}.txt", usecols=range(2, 22), dtype=np.float64)
    return table[:, 3 + AFFORDANCES.index(affordance)]


def strict_json(path: Path) -> dict:
    def refuse(constant):
        raise AssertionError(f"{path} holds {constant}, which is not JSON")

    return json.loads(path.read_text(), parse_constant=refuse)


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def sim(p: np.ndarray, t: np.ndarray) -> float:
    return float(np.minimum(p / (p.sum() + 1e-12), t / (t.sum() + 1e-12)).sum())


def test_eval_end_to_end_on_the_real_samples(tree, published_checkpoint, tmp_path, capsys):
    out = tmp_path / "results" / "seen.json"
    argv = ["--data", str(tree), "--setting", "Seen", "--checkpoint", str(published_checkpoint), "--out", str(out),
            "--save-predictions", "--device", "cpu", "--batch-size", "2", "--no-progress"]
    assert eval_main(argv) == 0
    printed = capsys.readouterr().out
    for title in ("Seen: 3 pairs", "Per affordance", "Per object"):
        assert title in printed
    per_object_table = printed[printed.index("Per object"):].splitlines()
    assert [cell.strip() for cell in per_object_table[1].split("|")] == ["Metric", "Bag", "Chair"]
    assert [line.split("|")[0].strip() for line in per_object_table[3:7]] == list(METRICS)

    results = strict_json(out)
    assert results["checkpoint"] == str(published_checkpoint.resolve()) and results["checkpoint_epoch"] == 79
    assert results["model_config"] == iag.IAGConfig().to_dict() and results["published_architecture"] is True
    assert results["eval"]["setting"] == "Seen" and results["eval"]["corruption"] is None and results["eval"]["split"] == "test"
    assert list(results["per_object"]) == ["Bag", "Chair"] and list(results["per_affordance"]) == ["lift", "sit"]
    assert results["per_object"]["Bag"]["pairs"] == 2 and results["overall"]["pairs"] == 3
    samples = results["samples"]
    assert [s["object"] for s in samples] == ["Bag", "Chair", "Bag"]
    assert [Path(s["cloud"]).name for s in samples] == ["Point_Test_Bag_1.txt", "Point_Test_Chair_1.txt", "Point_Test_Bag_1.txt"]

    # Against an independent computation from the saved heatmaps and the raw files.
    predictions = np.load(output_paths(out)["predictions"])
    heatmaps, labels, index = predictions["heatmaps"], predictions["labels"], predictions["point_index"]
    assert heatmaps.shape == labels.shape == index.shape == (3, 2048)
    assert [Path(p).name for p in predictions["image_paths"]] == [f"{PAIRS[c][0]}.jpg" for c in ("Bag", "Chair", "Bag")]
    for k, cls in enumerate(("Bag", "Chair", "Bag")):
        truth = raw_labels(cls)
        np.testing.assert_allclose(labels[k], truth[index[k]], atol=1e-6)
        assert np.count_nonzero(truth >= 0.5) > 0
        assert samples[k]["AUC"] == pytest.approx(100 * roc_auc_score(truth[index[k]] >= 0.5, heatmaps[k]), abs=1e-9)
        assert samples[k]["MAE"] == pytest.approx(np.abs(heatmaps[k] - truth[index[k]]).mean(), abs=1e-6)
        assert samples[k]["SIM"] == pytest.approx(sim(heatmaps[k].astype(np.float64), truth[index[k]]), abs=1e-6)
    np.testing.assert_allclose(heatmaps[0], heatmaps[2], atol=1e-6)  # the same pair (in another batch), the same heatmap
    assert results["overall"]["AUC"] == pytest.approx(np.mean([s["AUC"] for s in samples]))
    assert results["per_object"]["Chair"]["MAE"] == pytest.approx(samples[1]["MAE"])

    # The CSVs hold the same figures.
    paths = output_paths(out)
    rows = read_csv(paths["per_object"])
    assert [r["object"] for r in rows] == ["Bag", "Chair"]
    assert float(rows[0]["aIOU"]) == pytest.approx(results["per_object"]["Bag"]["aIOU"])
    assert [r["group"] for r in read_csv(paths["overall"])] == ["overall"]
    assert [r["affordance"] for r in read_csv(paths["per_affordance"])] == ["lift", "sit"]
    per_sample = read_csv(paths["per_sample"])
    assert [float(r["SIM"]) for r in per_sample] == pytest.approx([s["SIM"] for s in samples])
    assert [r["predicted_in_object"] for r in per_sample] == [s["predicted_in_object"] for s in samples]
    assert not list(out.parent.glob(".*.tmp"))

    # The top-1 shares, counted from the samples: in the JSON and on the console.
    network = np.mean([s["predicted_affordance"] == s["affordance"] for s in samples])
    in_object = np.mean([s["predicted_in_object"] == s["affordance"] for s in samples])
    assert all(s["predicted_in_object"] in OBJECT_AFFORDANCES[s["object"]] for s in samples)
    assert results["top1"] == pytest.approx({"network": network, "in_object": in_object})
    assert (f"top-1 affordance: {100 * network:.2f}% of 3 pairs; among the object's affordances: {100 * in_object:.2f}%"
            in printed)


def run_small(tree: Path, checkpoint: Path, out: Path, *extra: str) -> dict:
    argv = ["--data", str(tree), "--setting", "Seen", "--checkpoint", str(checkpoint), "--out", str(out),
            "--save-predictions", "--device", "cpu", "--no-progress", *extra]
    assert eval_main(argv) == 0
    return strict_json(out)


def test_corruption_is_seeded_and_the_ground_truth_follows_the_kept_points(tree, small_checkpoint, tmp_path, capsys):
    clean = run_small(tree, small_checkpoint, tmp_path / "clean.json")
    dropped = run_small(tree, small_checkpoint, tmp_path / "dropout.json", "--corrupt", "dropout:0.5", "--seed", "3")
    again = run_small(tree, small_checkpoint, tmp_path / "again.json", "--corrupt", "dropout:0.5", "--seed", "3")
    capsys.readouterr()
    assert dropped["eval"]["corruption"] == {"kind": "dropout", "level": 0.5} and dropped["eval"]["seed"] == 3
    assert clean["model_config"] == SMALL.to_dict() and clean["published_architecture"] is False
    assert clean["checkpoint_epoch"] == 3

    base = np.load(tmp_path / "clean_predictions.npz")
    np.testing.assert_array_equal(base["point_index"], np.tile(np.arange(2048), (3, 1)))
    pred = np.load(tmp_path / "dropout_predictions.npz")
    for k, cls in enumerate(("Bag", "Chair", "Bag")):
        index = pred["point_index"][k]
        assert len(np.unique(index)) == 1024  # half the points were dropped, the rest repeat kept ones
        np.testing.assert_allclose(pred["labels"][k], raw_labels(cls)[index], atol=1e-6)
    # Pairs 0 and 2 are the same files but get their own corruption draws.
    assert not np.array_equal(pred["point_index"][0], pred["point_index"][2])
    assert not np.allclose(pred["heatmaps"], base["heatmaps"])
    np.testing.assert_array_equal(pred["heatmaps"], np.load(tmp_path / "again_predictions.npz")["heatmaps"])
    assert again["overall"] == dropped["overall"]
    # Metrics are computed on the corrupted pairs.
    k = 1
    assert dropped["samples"][k]["MAE"] == pytest.approx(np.abs(pred["heatmaps"][k] - pred["labels"][k]).mean(), abs=1e-6)


def test_evaluate_batches_and_groups_like_single_pairs(tree, small_checkpoint):
    model = iag.load_model(small_checkpoint)
    dataset = PiadDataset(tree, "Seen", "test")
    result = evaluate(model, dataset, batch_size=2, progress=False, keep_predictions=True)
    assert [s["index"] for s in result.samples] == [0, 1, 2]
    with torch.no_grad():
        for k in range(3):
            item = dataset[k]
            out = model(item["img"][None], item["points"], item["sub_box"][None], item["obj_box"][None])
            np.testing.assert_allclose(result.heatmaps[k], out.heatmap[0].numpy(), atol=1e-5)
            assert result.samples[k]["predicted_affordance"] == AFFORDANCES[int(out.logits.argmax())]
            own = [AFFORDANCES.index(name) for name in OBJECT_AFFORDANCES[item["object_class"]]]
            assert result.samples[k]["predicted_in_object"] == AFFORDANCES[own[int(out.logits[0, own].argmax())]]
    expected = piad_metrics(result.heatmaps, result.labels)
    assert {m: result.overall[m] for m in METRICS} == pytest.approx({m: expected[m] for m in METRICS})
    bag = piad_metrics(result.heatmaps[[0, 2]], result.labels[[0, 2]])
    assert {m: result.per_object["Bag"][m] for m in METRICS} == pytest.approx({m: bag[m] for m in METRICS})
    assert result.per_affordance["lift"] == result.per_object["Bag"]
    assert not model.training


def test_bad_inputs_exit_2_with_a_clear_message(tree, small_checkpoint, tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"\x00not a checkpoint" * 10)
    good = ["--setting", "Seen", "--device", "cpu", "--no-progress"]
    cases = [
        (["--data", str(tree), "--checkpoint", str(tmp_path / "missing.pt"), "--out", str(tmp_path / "r.json")], "missing.pt: no such checkpoint file"),
        (["--data", str(tmp_path / "nodata"), "--checkpoint", str(small_checkpoint), "--out", str(tmp_path / "r.json")], "nodata: no such folder"),
        (["--data", str(tree), "--checkpoint", str(small_checkpoint), "--out", str(blocker / "r.json")], "cannot write output here"),
        (["--data", str(tree), "--checkpoint", str(small_checkpoint), "--out", str(tmp_path / "r.txt")], "expected a .json file name"),
        (["--data", str(tree), "--checkpoint", str(small_checkpoint), "--out", str(tmp_path / "r.json"), "--corrupt", "blur"], "unknown kind 'blur'"),
        (["--data", str(tree), "--checkpoint", str(garbage), "--out", str(tmp_path / "r.json")], "garbage.pt: not a"),
    ]
    for argv, message in cases:
        assert eval_main([*argv, *good]) == 2, message
        err = capsys.readouterr().err
        assert err.startswith("error: ") and message in err and "Traceback" not in err
    assert not list(tmp_path.glob("r*"))


def test_console_script_reports_a_missing_checkpoint(tree, tmp_path):
    script = Path(sys.executable).parent / "iag-eval"
    command = [str(script)] if script.is_file() else [sys.executable, "-m", "iag.cli.eval"]
    done = subprocess.run(
        [*command, "--data", str(tree), "--setting", "Seen", "--checkpoint", str(tmp_path / "IAG_Seen.pt"), "--out", str(tmp_path / "r.json")],
        capture_output=True, text=True, timeout=120, env=dict(os.environ, OMP_NUM_THREADS="1"),
    )
    assert done.returncode == 2
    assert done.stderr.strip() == f"error: {tmp_path / 'IAG_Seen.pt'}: no such checkpoint file"
