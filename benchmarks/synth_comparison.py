"""The paper's comparison (Tab. 1 / Tab. 3) re-run on SynthPIAD: IAG, the Baseline, and the ablations.

Every variant gets the same backbones, data, seed and step budget; only the
fusion differs. Each run is a plain ``iag-train`` followed by ``iag-eval`` of
its validation-selected ``best.pt`` on the setting's test split, so the
table can be reproduced, or extended, from the command line:

    python benchmarks/synth_comparison.py --data data/synth_small --out runs/compare \
        --settings Seen Unseen --variants iag baseline no_jra no_arm --parallel 2

It writes ``OUT/comparison.json`` and ``OUT/comparison.md`` (the table, next to
the paper's PIAD figures) and prints the table. Runs already finished in OUT
are reused, so an interrupted comparison continues where it stopped.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

VARIANTS = {
    "iag": ("IAG", []),
    "baseline": ("Baseline", ["--no-jra", "--no-arm"]),
    "no_jra": ("IAG w/o JRA", ["--no-jra"]),
    "no_arm": ("IAG w/o ARM", ["--no-arm"]),
}

# The paper's PIAD results, AUC / aIOU in percent: IAG and Baseline from Tab. 1,
# the ablations (JRA only = w/o ARM, ARM only = w/o JRA) from Tab. 3.
PAPER = {
    "Seen": {
        "IAG": {"AUC": 84.85, "aIOU": 20.51, "SIM": 0.545, "MAE": 0.098},
        "Baseline": {"AUC": 68.49, "aIOU": 6.85, "SIM": 0.367, "MAE": 0.152},
        "IAG w/o ARM": {"AUC": 80.29, "aIOU": 14.31, "SIM": 0.495, "MAE": 0.121},
        "IAG w/o JRA": {"AUC": 78.67, "aIOU": 13.95, "SIM": 0.475, "MAE": 0.126},
    },
    "Unseen": {
        "IAG": {"AUC": 71.84, "aIOU": 7.95, "SIM": 0.352, "MAE": 0.127},
        "Baseline": {"AUC": 57.34, "aIOU": 3.95, "SIM": 0.318, "MAE": 0.235},
        "IAG w/o ARM": {"AUC": 66.25, "aIOU": 6.27, "SIM": 0.363, "MAE": 0.159},
        "IAG w/o JRA": {"AUC": 65.79, "aIOU": 5.99, "SIM": 0.358, "MAE": 0.162},
    },
}

ROOT = Path(__file__).resolve().parents[1]


def _bin(name: str) -> str:
    return str(Path(sys.executable).with_name(name))


def run_one(args: argparse.Namespace, setting: str, variant: str) -> dict:
    run_dir = Path(args.out) / f"{setting}_{variant}"
    results = run_dir / "test_results.json"
    env = dict(os.environ, OMP_NUM_THREADS=str(args.threads), MKL_NUM_THREADS=str(args.threads))
    start = time.time()
    if not results.exists():
        if not (run_dir / "train_done").exists():
            cmd = [
                _bin("iag-train"), "--data", args.data, "--setting", setting, "--out", str(run_dir),
                "--config", args.config, "--no-progress", "-q", *VARIANTS[variant][1],
            ]
            if (run_dir / "last.pt").exists():
                cmd.append("--resume")
            subprocess.run(cmd, check=True, env=env)
            (run_dir / "train_done").write_text("")
        ckpt = run_dir / ("best.pt" if (run_dir / "best.pt").exists() else "last.pt")
        subprocess.run(
            [_bin("iag-eval"), "--data", args.data, "--setting", setting, "--checkpoint", str(ckpt),
             "--out", str(results), "--batch-size", "8"],
            check=True, env=env, stdout=subprocess.DEVNULL,
        )
    data = json.loads(results.read_text())
    overall = data["overall"]
    return {
        "setting": setting, "variant": variant, "name": VARIANTS[variant][0],
        "AUC": overall["AUC"], "aIOU": overall["aIOU"], "SIM": overall["SIM"], "MAE": overall["MAE"],
        "pairs": overall.get("pairs"), "seconds": round(time.time() - start, 1),
    }


def table(rows: list[dict]) -> str:
    lines = [
        "| setting | method | AUC | aIOU | SIM | MAE | PIAD (paper) AUC / aIOU / SIM / MAE |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        paper = PAPER.get(r["setting"], {}).get(r["name"])
        ref = f"{paper['AUC']:.2f} / {paper['aIOU']:.2f} / {paper['SIM']:.3f} / {paper['MAE']:.3f}" if paper else "-"
        lines.append(
            f"| {r['setting']} | {r['name']} | {r['AUC']:.2f} | {r['aIOU']:.2f} | {r['SIM']:.3f} | {r['MAE']:.3f} | {ref} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="a SynthPIAD (or PIAD) root")
    parser.add_argument("--out", required=True, help="folder for the runs and the table")
    parser.add_argument("--config", default=str(ROOT / "assets" / "demo_train_config.json"),
                        help="training settings shared by every variant (a TrainConfig JSON)")
    parser.add_argument("--settings", nargs="+", default=["Seen", "Unseen"])
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--parallel", type=int, default=1, help="runs at once")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per run")
    args = parser.parse_args(argv)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    # IAG and the Baseline in every setting first, then the ablations.
    core = [v for v in args.variants if v in ("iag", "baseline")]
    rest = [v for v in args.variants if v not in core]
    jobs = [(s, v) for group in (core, rest) for s in args.settings for v in group]
    with ThreadPoolExecutor(max_workers=max(1, args.parallel)) as pool:
        rows = list(pool.map(lambda job: run_one(args, *job), jobs))
    rows.sort(key=lambda r: (args.settings.index(r["setting"]), args.variants.index(r["variant"])))
    text = table(rows)
    (Path(args.out) / "comparison.json").write_text(json.dumps({"config": args.config, "rows": rows}, indent=2))
    (Path(args.out) / "comparison.md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
