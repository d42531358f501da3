"""The paper's comparison (Tab. 1 / Tab. 3) re-run on SynthPIAD: IAG, the Baseline, and the ablations.

Every variant gets the same backbones, data, seed and step budget; only the
fusion differs. Each run is a plain ``iag-train`` followed by ``iag-eval`` of
its validation-selected ``best.pt`` on the setting's test split, so the
table can be reproduced, or extended, from the command line:

    python benchmarks/synth_comparison.py --data data/synth_small --out runs/compare \
        --settings Seen Unseen --variants iag baseline no_jra no_arm --parallel 2

Training runs in stages (``--stages EPOCHS:LR ...``), each a fresh cosine
schedule started from the previous stage's ``best.pt``, and every stage is
evaluated, so the table shows each method at every budget. It writes
``OUT/comparison.json``, ``OUT/comparison.md`` (the tables, next to the paper's
PIAD figures) and ``OUT/comparison.png`` (test AUC / aIOU against epochs), and
prints the tables. Runs already finished in OUT are reused, so an interrupted
comparison continues where it stopped.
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


def parse_stage(text: str) -> tuple[int, float]:
    """``EPOCHS:LR``, e.g. ``5:1e-3``."""
    try:
        epochs, lr = text.split(":")
        stage = int(epochs), float(lr)
    except ValueError:
        raise argparse.ArgumentTypeError(f"stage {text!r}: expected EPOCHS:LR, e.g. 5:1e-3") from None
    if stage[0] < 1 or not stage[1] > 0:
        raise argparse.ArgumentTypeError(f"stage {text!r}: epochs must be >= 1 and lr > 0")
    return stage


def stage_dir(out: str, setting: str, variant: str, stage: int) -> Path:
    name = f"{setting}_{variant}" + ("" if stage == 1 else f"_stage{stage}")
    return Path(out) / name


def _evaluate(args: argparse.Namespace, setting: str, run_dir: Path, env: dict) -> dict:
    results = run_dir / "test_results.json"
    if not results.exists():
        ckpt = run_dir / ("best.pt" if (run_dir / "best.pt").exists() else "last.pt")
        subprocess.run(
            [_bin("iag-eval"), "--data", args.data, "--setting", setting, "--checkpoint", str(ckpt),
             "--out", str(results), "--batch-size", "8"],
            check=True, env=env, stdout=subprocess.DEVNULL,
        )
    return json.loads(results.read_text())["overall"]


def run_one(args: argparse.Namespace, setting: str, variant: str) -> list[dict]:
    """Train one variant through every stage; each stage starts from the previous stage's best.pt."""
    env = dict(os.environ, OMP_NUM_THREADS=str(args.threads), MKL_NUM_THREADS=str(args.threads))
    rows, epochs_so_far, previous = [], 0, None
    for number, (epochs, lr) in enumerate(args.stages, start=1):
        run_dir = stage_dir(args.out, setting, variant, number)
        start = time.time()
        if not (run_dir / "train_done").exists():
            cmd = [
                _bin("iag-train"), "--data", args.data, "--setting", setting, "--out", str(run_dir),
                "--config", args.config, "--epochs", str(epochs), "--lr", str(lr),
                "--no-progress", "-q", *VARIANTS[variant][1],
            ]
            if args.seed is not None:
                cmd += ["--seed", str(args.seed)]
            if previous is not None:
                cmd += ["--init", str(previous)]
            if (run_dir / "last.pt").exists():
                cmd.append("--resume")
            subprocess.run(cmd, check=True, env=env)
            (run_dir / "train_done").write_text("")
        overall = _evaluate(args, setting, run_dir, env)
        epochs_so_far += epochs
        previous = run_dir / ("best.pt" if (run_dir / "best.pt").exists() else "last.pt")
        rows.append({
            "setting": setting, "variant": variant, "name": VARIANTS[variant][0],
            "stage": number, "epochs": epochs_so_far,
            "AUC": overall["AUC"], "aIOU": overall["aIOU"], "SIM": overall["SIM"], "MAE": overall["MAE"],
            "pairs": overall.get("pairs"), "seconds": round(time.time() - start, 1),
        })
    return rows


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


def plot_budget(rows: list[dict], path: Path) -> None:
    """Test AUC and aIOU against training epochs, one line per method, Seen and Unseen side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from iag.atomic import atomic_path

    settings = [s for s in ("Seen", "Unseen") if any(r["setting"] == s for r in rows)]
    figure, axes = plt.subplots(2, len(settings), figsize=(4.6 * len(settings), 6.4), squeeze=False)
    for col, setting in enumerate(settings):
        for row, metric in enumerate(("AUC", "aIOU")):
            ax = axes[row][col]
            for name in dict.fromkeys(r["name"] for r in rows):
                points = sorted((r["epochs"], r[metric]) for r in rows if r["setting"] == setting and r["name"] == name)
                if points:
                    ax.plot(*zip(*points), marker="o", label=name)
            ax.set_title(f"{setting}: test {metric}")
            ax.set_xlabel("training epochs")
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    figure.tight_layout()
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format="png", dpi=120)
    plt.close(figure)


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
    parser.add_argument("--seed", type=int, default=None,
                        help="training seed (initialisation, validation split, pairing, crops) for every run; "
                             "default: the config's. Use another --out per seed")
    parser.add_argument("--stages", nargs="+", type=parse_stage, default=[(5, 1e-3), (8, 5e-4)],
                        metavar="EPOCHS:LR",
                        help="training stages, each a fresh cosine schedule from the previous stage's "
                             "best.pt (default: 5:1e-3 8:5e-4, the demo model's first two stages)")
    args = parser.parse_args(argv)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    # IAG and the Baseline in every setting first, then the ablations.
    core = [v for v in args.variants if v in ("iag", "baseline")]
    rest = [v for v in args.variants if v not in core]
    jobs = [(s, v) for group in (core, rest) for s in args.settings for v in group]
    with ThreadPoolExecutor(max_workers=max(1, args.parallel)) as pool:
        runs = list(pool.map(lambda job: run_one(args, *job), jobs))
    every = [row for stages in runs for row in stages]
    every.sort(key=lambda r: (r["stage"], args.settings.index(r["setting"]), args.variants.index(r["variant"])))
    final = [r for r in every if r["stage"] == len(args.stages)]
    budgets = sorted({r["epochs"] for r in every})
    text = "\n\n".join(
        f"After {epochs} epoch{'' if epochs == 1 else 's'}:\n\n" + table([r for r in every if r["epochs"] == epochs]) for epochs in budgets
    )
    config = Path(args.config).resolve()
    shown_config = str(config.relative_to(ROOT)) if config.is_relative_to(ROOT) else str(config)
    summary = {"config": shown_config, "seed": args.seed, "stages": [list(s) for s in args.stages], "rows": final, "all_stages": every}
    (Path(args.out) / "comparison.json").write_text(json.dumps(summary, indent=2))
    (Path(args.out) / "comparison.md").write_text(text + "\n")
    plot_budget(every, Path(args.out) / "comparison.png")
    print(text)


if __name__ == "__main__":
    main()
