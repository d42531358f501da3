"""Speed and memory of the explorer's Results tab on this machine.

Prints one JSON object:

- ``evaluate_106_s``: the bundled SynthPIAD Seen test split (106 pairs)
  evaluated with the bundled demo model, as the tab's "Evaluate" runs it
  (:func:`iag.evaluation.results.evaluate_split`, no cache; the dataset's files read
  included); ``cache_hit_s``: the same from the disk cache in a new process
  (a fresh cache object);
- ``load_10k_s`` / ``charts_10k_s``: a results file of 10,000 pairs written by
  ``iag-eval``'s own writer (synthesised from the 106 real records), loaded by
  the tab ("Load results": read, checked, tables) and every chart drawn with
  the ranked table (``show``); target for both together <= 2 s;
- ``open_pair_s``: "Open pair" on a ranked pair until its grounding is shown
  (image and cloud read, cloud encoded, grounded; the first time, nothing cached);
- ``memory_10k_mb``: Python heap held by the 10,000 pairs' results
  (tracemalloc, after loading; the file's parsed JSON freed), and the peak while loading;
- ``resnet18_b1_s``: resnet18's batch-1 forward as a yardstick (shared machines: ratios travel).

    python benchmarks/results.py [--pairs 10000] [--threads 1]
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
import torch
import torchvision

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import iag  # noqa: E402
from iag.evaluation.eval_result import EvalResult  # noqa: E402
from iag.evaluation.eval_files import write_results  # noqa: E402
from iag.evaluation.metrics import METRIC_NAMES  # noqa: E402
from iag.evaluation.results import ResultsCache, evaluate_split, read_eval_results, results_key  # noqa: E402

from timing import median_time  # noqa: E402 (benchmarks/timing.py, beside this script)
from explorer.app import open_context  # noqa: E402
from explorer.server import DEFAULT_CHECKPOINT, DEFAULT_DATA  # noqa: E402
from explorer.headless import headless_session  # noqa: E402
from explorer.panels.results import results_panel  # noqa: E402


def synthesise(samples: list[dict], pairs: int, seed: int = 0) -> list[dict]:
    """``pairs`` per-sample records cycling through the real ones, metrics perturbed (names kept: they open)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(pairs):
        s = dict(samples[i % len(samples)])
        s["index"] = i
        for name, scale, high in (("AUC", 5.0, 100.0), ("aIOU", 5.0, 100.0), ("SIM", 0.05, 1.0), ("MAE", 0.02, 1.0)):
            s[name] = float(np.clip(s[name] + rng.normal(0.0, scale), 0.0, high))  # NaN (undefined) stays NaN
        out.append(s)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=10_000)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    figures: dict[str, object] = {"threads": args.threads, "pairs": args.pairs}

    with tempfile.TemporaryDirectory(prefix="iag-results-bench-") as tmp:
        tmp = Path(tmp)
        model = iag.load_model(DEFAULT_CHECKPOINT)
        key = results_key(DEFAULT_CHECKPOINT, DEFAULT_DATA, "Seen")
        started = time.perf_counter()
        evaluated = evaluate_split(model, key, cache=ResultsCache(tmp / "cache"), model_name="demo_model")
        figures["evaluate_106_s"] = round(time.perf_counter() - started, 2)
        figures["evaluate_106_line"] = evaluated.overall_line()
        started = time.perf_counter()
        again = evaluate_split(model, key, cache=ResultsCache(tmp / "cache"))
        figures["cache_hit_s"] = round(time.perf_counter() - started, 3)
        assert again.source == "cache"

        # A 10,000-pair RESULTS.json written by iag-eval's own writer.
        real = [
            {"index": int(evaluated.index[i]), "pair": 0, "object": evaluated.objects[i], "affordance": evaluated.affordances[i],
             "predicted_affordance": evaluated.predicted[i], "image": evaluated.images[i], "box": "", "cloud": evaluated.clouds[i],
             **{m: float(evaluated.values[m][i]) for m in METRIC_NAMES}}
            for i in range(len(evaluated))
        ]
        records = synthesise(real, args.pairs)
        out = tmp / "cache" / "big.json"  # the "Results file" field reads only under the data, cache and start folders
        info = {"checkpoint": str(DEFAULT_CHECKPOINT.resolve()), "checkpoint_sha256": key.checkpoint_sha256,
                "eval": {"data": key.data, "setting": "Seen", "split": "test", "corruption": None, "seed": 0}}
        write_results(EvalResult.from_samples(records), out, info)
        figures["file_10k_mb"] = round(out.stat().st_size / 1e6, 1)
        del records

        context = open_context(DEFAULT_DATA, "Seen", [DEFAULT_CHECKPOINT], "cpu", warm_up=False, cache_dir=tmp / "cache")
        with headless_session(context) as session:
            panel = results_panel(session)
            started = time.perf_counter()
            loaded = read_eval_results(out, panel.key(), model="demo_model", checkpoint=DEFAULT_CHECKPOINT)
            _ = loaded.overall, loaded.per_affordance, loaded.per_object, loaded.confusion
            figures["load_10k_s"] = round(time.perf_counter() - started, 3)
            started = time.perf_counter()
            panel.show(loaded)
            figures["charts_10k_s"] = round(time.perf_counter() - started, 3)
            started = time.perf_counter()
            assert panel.load_path(str(out))  # the button's whole path: read, check, tables, charts, table
            figures["load_and_draw_10k_s"] = round(time.perf_counter() - started, 3)
            assert len(panel.shown.results) == args.pairs

            # "Open pair": until the opened pair's grounding is shown.
            timings = []
            for rank in (1, 2, 3):
                started = time.perf_counter()
                assert panel.open_rank(rank)
                assert session.wait_idle(60) and session.state.is_current
                timings.append(time.perf_counter() - started)
            figures["open_pair_s"] = [round(t, 3) for t in timings]

        gc.collect()
        tracemalloc.start()
        before = tracemalloc.get_traced_memory()[0]
        held = read_eval_results(out)
        _ = held.overall, held.per_affordance, held.per_object, held.confusion, held.image_names, held.cloud_names
        gc.collect()
        current, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        figures["memory_10k_mb"] = round((current - before) / 1e6, 1)
        figures["memory_10k_peak_load_mb"] = round((peak - before) / 1e6, 1)

    net = torchvision.models.resnet18().eval()
    image = torch.randn(1, 3, 224, 224)
    with torch.inference_mode():
        figures["resnet18_b1_s"] = round(median_time(lambda: net(image), 5), 4)
    print(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
