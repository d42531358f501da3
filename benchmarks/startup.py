"""How fast ``iag-explore`` answers: launch -> page served -> first heatmap drawn, in headless Chromium.

Launches the command as a user does (``python -m explorer -v``, a subprocess
on a free loopback port) with Chromium and a tab already open, as a user's
browser is before they type the command; the tab asks for the URL from the
moment of launch and again every 50 ms until it is served. Then:

- *served*: the tab's first successful response for the page;
- *gui*: the sidebar's tabs are there (the text "Heatmap", polled in the page);
- *heatmap*: then screenshots of the 3D view are taken until the prediction
  cloud at its centre shows the grey-red map's colours (pixels with G = B and
  R clearly above them, the paper's colours).

All are seconds from just before the process starts; beside each, the
CPU seconds the explorer's process had used by then (``*_cpu_s``): on a
loaded machine the wall times stretch with the load, the CPU times do not,
and on a quiet one the two nearly agree (the start-up is one CPU-bound thread);
and the CPU seconds Chromium (with Playwright's driver) used (``*_browser_cpu_s``).
``stages_s`` says where the seconds go, read from the lines the explorer logs
with ``-v`` as they arrive: to the URL printed (interpreter, viser, serving),
import (torch and the network code), model read, dataset index, first
encoding, page build, the first tab's GUI and grounding (to its first update
pass), and the first frame in the browser, which the explorer cannot log: from
its first update pass's line to the screenshot that showed the heatmap (so it
includes up to one screenshot's time, ``screenshot_s``). Runs the bundled
default (``assets/``) and a published-size checkpoint (the authors'
architecture, ResNet-18 and full width, fresh weights, saved with
``iag.save_checkpoint``) on the bundled data. Prints one JSON object and
saves the last screenshot of each run to ``--shots``.

    python benchmarks/startup.py [--runs 2] [--models default,published] [--baseline OLD_CHECKOUT]
"""

from __future__ import annotations

import argparse
import io
import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
from PIL import Image
from playwright.sync_api import Error as PlaywrightError
from playwright.sync_api import TimeoutError as PlaywrightTimeout
from playwright.sync_api import sync_playwright

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

CHROMIUM = "/usr/bin/chromium"
# As tests/conftest.py: software WebGL, nothing in the background.
CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
    "--no-first-run", "--disable-sync", "--enable-unsafe-swiftshader",
]
MIN_HEAT_PIXELS = 150  # grey-red pixels at the view's centre that count as a drawn heatmap


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def published_checkpoint(folder: Path) -> Path:
    """A checkpoint the size of the authors' files: their architecture with fresh weights."""
    import iag

    path = folder / "published_size.pt"
    iag.save_checkpoint(path, iag.load_model(None))
    return path


def heat_pixels(png: bytes) -> int:
    """Pixels of the grey-red map (R above G = B) in the middle of a screenshot of the 3D view.

    The middle is where the prediction cloud is drawn (the camera looks at
    it); the interaction image and the ground truth lie to either side.
    """
    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int16)
    height, width = rgb.shape[:2]
    half = int(0.2 * height)
    centre = rgb[height // 2 - half: height // 2 + half, width // 2 - half: width // 2 + half]
    r, g, b = centre[..., 0], centre[..., 1], centre[..., 2]
    return int(np.count_nonzero((r - g >= 30) & (np.abs(g - b) <= 6)))


def cpu_seconds(pid: int) -> float:
    """CPU time (user + system) a process has used so far: on a quiet machine, about its wall time."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def browser_cpu_seconds(exclude: int) -> float:
    """CPU time used so far by this script's other descendants (Playwright's driver and Chromium)."""
    children: dict[int, list[tuple[int, float]]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                fields = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            ticks = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
            children.setdefault(int(fields[1]), []).append((int(entry), ticks))
    total, todo = 0.0, [os.getpid()]
    while todo:
        for pid, seconds in children.get(todo.pop(), []):
            if pid != exclude:
                total += seconds
                todo.append(pid)
    return total


def canvas_box(page) -> dict | None:
    boxes = [c.bounding_box() for c in page.locator("canvas").all()]
    boxes = [b for b in boxes if b and b["width"] > 100]
    return max(boxes, key=lambda b: b["width"] * b["height"]) if boxes else None


# Where the seconds go: each stage from the explorer's own -v log, from the line that starts it to the one that ends it.
STAGES = (
    ("import", r"loading: importing torch", r"imported the network code"),
    ("model read", r"loading: reading ", r"explorer.app: loaded "),
    ("dataset index", r"loading: indexing ", r"catalog: indexed "),
    ("first encoding", r"loading: encoding the first cloud", r"context: encoded "),
    ("page build", r"loading: building the page", r"iag-explore: ready"),
    ("first tab's GUI and grounding", r"iag-explore: ready", r"first update pass in"),
)


def stages(printed: list[tuple[float, str]], launched_to_served: float | None, heatmap_s: float | None) -> dict:
    """Seconds of each start-up stage, from when the explorer's log lines reached this script.

    Before the first line: the interpreter starting, importing viser and
    serving (``to URL printed``). After the last: the heatmap's trip to the
    browser and its drawing, which the explorer cannot see (``first frame in
    the browser``: from the first update pass's log line to the screenshot
    that showed the heatmap). The times are those at which this script read
    each line, a few ms after the explorer wrote it.
    """
    def first(pattern: str, after: float = 0.0) -> float | None:
        return next((at for at, line in printed if at >= after and re.search(pattern, line)), None)

    out: dict[str, float | None] = {"to URL printed": first(r"iag-explore: open ")}
    for name, begin, end in STAGES:
        start = first(begin)
        stop = first(end, start) if start is not None else None
        out[name] = round(stop - start, 3) if start is not None and stop is not None else None
    last = first(r"first update pass in")
    out["first frame in the browser"] = round(heatmap_s - last, 3) if heatmap_s is not None and last is not None else None
    out["page served (browser)"] = launched_to_served
    return out


def one_run(browser, argv: list[str], timeout: float, shot: Path, repo: Path = REPO) -> dict:
    """One launch with the page already open and asking for the URL; seconds from launch to each milestone."""
    port = free_port()
    env = dict(os.environ, PYTHONPATH=str(repo), PYTHONUNBUFFERED="1")
    context = browser.new_context(viewport={"width": 1400, "height": 900})
    page = context.new_page()  # the browser and the tab are open before the command is typed
    printed: list[tuple[float, str]] = []

    def read() -> None:
        for line in process.stdout:
            printed.append((round(time.perf_counter() - started, 3), line.rstrip()))

    browser_before = browser_cpu_seconds(exclude=-1)
    started = time.perf_counter()
    process = subprocess.Popen(
        [sys.executable, "-m", "explorer", "--port", str(port), "-v", *argv],
        cwd=repo, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    threading.Thread(target=read, daemon=True).start()
    result: dict = {}
    tries = 0
    try:
        url = f"http://127.0.0.1:{port}/"
        # The tab asks for the page from the moment of launch, again every 50 ms until it is served.
        while True:
            if process.poll() is not None or time.perf_counter() - started > timeout:
                raise RuntimeError("the explorer did not serve its page:\n" + "\n".join(line for _, line in printed))
            shown = [m.group(0) for _, line in printed if (m := re.search(r"http://[\d.]+:\d+", line))]
            url = shown[0] + "/" if shown else url  # viser moves on when the port was taken meanwhile
            tries += 1
            try:
                response = page.goto(url, wait_until="commit", timeout=2000)
            except PlaywrightError:  # refused: nothing listens yet
                time.sleep(0.05)
                continue
            if response is not None and response.ok:
                result["served_s"] = time.perf_counter() - started
                result["served_cpu_s"] = cpu_seconds(process.pid)
                break
            time.sleep(0.05)
        result["requests_before_served"] = tries
        # Screenshots cost the browser CPU that the loading needs: wait in the page for the full GUI first.
        page.wait_for_function("document.body.innerText.includes('Heatmap')", polling=100, timeout=timeout * 1000)
        result["gui_s"] = time.perf_counter() - started
        png, shot_seconds = b"", []
        while True:
            if process.poll() is not None or time.perf_counter() - started > timeout:
                raise RuntimeError("no heatmap was drawn:\n" + "\n".join(line for _, line in printed))
            box = canvas_box(page)
            if box is None:
                page.wait_for_timeout(50)
                continue
            taken = time.perf_counter()
            try:
                png = page.screenshot(clip=box, timeout=5000)
            except PlaywrightTimeout:  # a starved browser; the run's own timeout decides
                continue
            shot_seconds.append(time.perf_counter() - taken)
            if heat_pixels(png) >= MIN_HEAT_PIXELS:
                result["heatmap_s"] = time.perf_counter() - started
                result["heatmap_cpu_s"] = cpu_seconds(process.pid)
                result["heatmap_browser_cpu_s"] = browser_cpu_seconds(exclude=process.pid) - browser_before
                break
        shot.write_bytes(png)
        result["heat_pixels"] = heat_pixels(png)
        result["screenshot_s"] = float(np.median(shot_seconds))  # the resolution of heatmap_s
        time.sleep(0.2)  # the last log lines
    finally:
        process.terminate()
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            process.kill()
        context.close()
    result["stages_s"] = stages(printed, round(result["served_s"], 3), result.get("heatmap_s"))
    result["printed"] = [f"{at:6.2f} {line}" for at, line in printed]
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=2)
    parser.add_argument("--models", default="default,published", help="comma-separated: default, published")
    parser.add_argument("--timeout", type=float, default=240.0, help="seconds a run may take")
    parser.add_argument("--shots", type=Path, default=Path("/tmp/startup_shots"))
    parser.add_argument("--baseline", type=Path, default=None,
                        help="another checkout (e.g. `git archive` of an older commit) launched in turn with this one, for ratios")
    args = parser.parse_args()

    args.shots.mkdir(parents=True, exist_ok=True)
    report: dict = {"cpu_count": os.cpu_count(), "load_average_before": os.getloadavg()}
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as playwright:
        setups = {"default": []}
        if "published" in args.models.split(","):
            setups["published"] = ["--checkpoint", str(published_checkpoint(Path(tmp)))]
            report["published_checkpoint_mb"] = round(Path(setups["published"][1]).stat().st_size / 1e6, 1)
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            for name in args.models.split(","):
                repos = {name: REPO} | ({f"{name} baseline": args.baseline} if args.baseline else {})
                for i in range(args.runs):  # in turn, so that both see the same load
                    for label, repo in repos.items():
                        shot = args.shots / f"{label.replace(' ', '_')}_{i}.png"
                        report.setdefault(label, []).append(one_run(browser, setups[name], args.timeout, shot, repo))
        finally:
            browser.close()
    report["load_average_after"] = os.getloadavg()
    report["summary"] = {
        label: {"heatmap_s": [round(run["heatmap_s"], 2) for run in runs], "served_s": [round(run["served_s"], 2) for run in runs],
                "stages_s": [run["stages_s"] for run in runs]}
        for label, runs in report.items() if isinstance(runs, list) and runs and isinstance(runs[0], dict)
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
