"""Size and time of interactive pages (iag-render page): one pair and a 4x6 grid of test pairs.

    python benchmarks/share_page.py [--data assets/synthpiad] [--checkpoint assets/demo_model.pt]

Prints one JSON object: per page the folder's total size, the viser client's
and the recorded scene's share, and the seconds ``iag-render page`` took
(reading, grounding, recording, writing). Targets: one pair <= 5 MB, a 4x6
grid <= 25 MB.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import tempfile
import time
from pathlib import Path

from iag.cli.render import main as render_main

ROOT = Path(__file__).resolve().parents[1]
TARGETS_MB = {"one pair": 5.0, "4x6 grid (24 pairs)": 25.0}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=ROOT / "assets" / "synthpiad")
    parser.add_argument("--checkpoint", type=Path, default=ROOT / "assets" / "demo_model.pt")
    parser.add_argument("--setting", default="Seen")
    args = parser.parse_args()
    report = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, extra in (("one pair", []), ("4x6 grid (24 pairs)", ["--pairs", "24"])):
            out = Path(tmp) / name.split()[0]
            started = time.perf_counter()
            with contextlib.redirect_stdout(io.StringIO()):  # its "wrote ..." lines; this prints one JSON object
                code = render_main(["page", "--data", str(args.data), "--setting", args.setting,
                                    "--checkpoint", str(args.checkpoint), *extra, "--out", str(out)])
            seconds = time.perf_counter() - started
            if code != 0:
                raise SystemExit(code)
            sizes = {p.name: p.stat().st_size for p in out.iterdir()}
            total = sum(sizes.values())
            report[name] = {
                "total_MB": round(total / 1e6, 3),
                "viser_client_MB": round(sizes["viewer.html"] / 1e6, 3),
                "scene_MB": round(sizes["scene.viser"] / 1e6, 3),
                "seconds": round(seconds, 2),
                "target_MB": TARGETS_MB[name],
                "within_target": total / 1e6 <= TARGETS_MB[name],
            }
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
