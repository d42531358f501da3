"""The explorer's memory with five browser tabs at work: ``iag-explore`` in its own process, as a user runs it.

Launches ``python -m explorer -v`` (the bundled default model and data) on a
free loopback port, waits until it is ready, connects 5 headless Chromium
tabs (5 browser contexts, each its own explorer session), waits for each
tab's first grounding, then drives all 5 at once for ``--seconds`` with the
soak test's kinds of action (``tests/test_soak.py``): pick another dataset
image, toggle the subject box, upload an image, upload a point cloud. Each
action waits for the explorer's answer before the next.

The explorer's resident memory (``VmRSS``, sampled every second) is printed
at the start (ready, no tab), after the tabs connected, its peak and the end,
each split into anonymous memory (the heap: tensors, caches, per-tab state)
and file-backed memory (mapped shared libraries: the CUDA build of torch maps
large ``.so`` files even on a CPU); with the largest mappings at the end
(``/proc/PID/smaps``, resident MB per file or ``[anon]``). Unlike the soak
test, which measures its pytest process and so everything the test suite
imported before, this is the explorer's own process alone.

Latency, from the browser's side (the explorer does not log its groundings'
times): an action's *round trip* is from the action in the page to the first
large websocket message the explorer sends back after it (at least
:data:`LARGE_FRAME_BYTES`: a heatmap's colours, sent after the grounding);
the next action waits until the explorer's messages have been quiet for
:data:`QUIET_S`. Also the explorer's own log of every cloud encoding
(``encoded ... in N ms``). Prints one JSON object.

    python benchmarks/explorer_memory.py [--seconds 60] [--tabs 5]
"""

from __future__ import annotations

import argparse
import asyncio
import io
import json
import os
import re
import socket
import statistics
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
from PIL import Image

REPO = Path(__file__).resolve().parents[1]
CHROMIUM = "/usr/bin/chromium"
# As tests/conftest.py: software WebGL, nothing in the background.
CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
    "--no-first-run", "--disable-sync", "--enable-unsafe-swiftshader",
]
ACTIONS = ("image", "boxes", "image upload", "image", "boxes", "cloud upload")  # as tests/test_soak.py
LARGE_FRAME_BYTES = 4096  # a message carrying a heatmap's colours (3 bytes a point) or more
QUIET_S = 0.3  # no message from the explorer for this long: the tab is idle again
ANSWER_LIMIT_S = 60.0
TOP_MAPPINGS = 12


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def memory_mb(pid: int) -> dict[str, float]:
    """Resident memory of ``pid`` in MB: all of it, anonymous, file-backed and shared memory (``/proc/PID/status``)."""
    fields = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "RssAnon", "RssFile", "RssShmem", "VmHWM"):
            fields[key] = round(int(value.split()[0]) / 1024, 1)
    return {"rss": fields["VmRSS"], "anon": fields["RssAnon"], "file": fields["RssFile"], "shmem": fields["RssShmem"],
            "peak_hwm": fields["VmHWM"]}


def rollup_mb(pid: int) -> dict[str, float]:
    """``/proc/PID/smaps_rollup`` in MB (Rss, Pss, Anonymous, Pss_Anon, Pss_File, Shared_Clean, Private_Dirty, ...)."""
    out = {}
    for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines()[1:]:
        key, _, value = line.partition(":")
        if value.strip().endswith("kB"):
            out[key] = round(int(value.split()[0]) / 1024, 1)
    return out


def largest_mappings(pid: int, top: int = TOP_MAPPINGS) -> list[dict[str, object]]:
    """Resident MB per mapped file (all its mappings together) or ``[anon]`` / ``[heap]`` / ..., largest first."""
    resident: dict[str, int] = defaultdict(int)
    name = "[anon]"
    for line in Path(f"/proc/{pid}/smaps").read_text().splitlines():
        head = line.split()
        if head and re.fullmatch(r"[0-9a-f]+-[0-9a-f]+", head[0]):
            name = head[5] if len(head) > 5 else "[anon]"
        elif line.startswith("Rss:"):
            resident[name] += int(head[1])
    ranked = sorted(resident.items(), key=lambda item: item[1], reverse=True)[:top]
    return [{"mapping": path, "rss_mb": round(kb / 1024, 1)} for path, kb in ranked]


def png_upload(k: int) -> bytes:
    rng = np.random.default_rng(k)
    buffer = io.BytesIO()
    Image.fromarray(rng.integers(0, 256, size=(120, 160, 3), dtype=np.uint8)).save(buffer, format="PNG")
    return buffer.getvalue()


def cloud_upload(k: int) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, np.random.default_rng(1000 + k).normal(size=(1500, 3)).astype(np.float32))
    return buffer.getvalue()


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q * (len(ordered) - 1))))]


def summary_ms(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    return {"n": len(values), "p50": round(1000 * statistics.median(values), 1),
            "p95": round(1000 * percentile(values, 0.95), 1), "max": round(1000 * max(values), 1)}


class Tab:
    """One browser tab and the messages its explorer session sent it (arrival times, sizes)."""

    def __init__(self, page):
        self.page = page
        self.frames: list[tuple[float, int]] = []
        self.errors: list[str] = []
        page.on("websocket", lambda ws: ws.on("framereceived", self._received))
        page.on("pageerror", lambda error: self.errors.append(str(error)))

    def _received(self, payload) -> None:
        self.frames.append((time.perf_counter(), len(payload)))

    async def answer(self, since: float) -> float | None:
        """Seconds from ``since`` to the first large message after it; then waits until the messages stop."""
        limit = since + ANSWER_LIMIT_S
        start = len(self.frames)
        while start > 0 and self.frames[start - 1][0] > since:
            start -= 1
        answered = None
        while time.perf_counter() < limit:
            if answered is None:
                answered = next((at for at, size in self.frames[start:] if size >= LARGE_FRAME_BYTES), None)
            last = self.frames[-1][0] if self.frames else since
            if answered is not None and time.perf_counter() - last > QUIET_S:
                return answered - since
            await asyncio.sleep(0.02)
        return answered - since if answered is not None else None


async def act(tab: Tab, action: str, k: int) -> None:
    page = tab.page
    if action == "image":
        await page.get_by_role("tab", name="Input").click()
        images = page.get_by_role("combobox", name="Image", exact=True)
        current = await images.input_value()
        await images.click()
        options = [name for name in await page.get_by_role("option").all_inner_texts() if name.strip()]
        others = [name.strip() for name in options if name.strip() != current]
        await page.get_by_role("option", name=others[k % len(others)], exact=True).first.click()
    elif action == "boxes":
        await page.get_by_role("tab", name="Boxes").click()
        await page.get_by_role("checkbox").first.click()  # the subject box off / on
    elif action == "image upload":
        await page.get_by_role("tab", name="Input").click()
        await page.locator("input[type=file]").first.set_input_files(
            files=[{"name": f"photo_{k}.png", "mimeType": "image/png", "buffer": png_upload(k)}])
    else:
        await page.get_by_role("tab", name="Input").click()
        await page.locator("input[type=file]").nth(1).set_input_files(
            files=[{"name": f"scan_{k}.npy", "mimeType": "application/octet-stream", "buffer": cloud_upload(k)}])


def run(seconds: float, tabs: int, timeout: float) -> dict:
    from playwright.async_api import async_playwright

    port = free_port()
    printed: list[tuple[float, str]] = []
    started = time.perf_counter()
    process = subprocess.Popen(
        [sys.executable, "-m", "explorer", "--port", str(port), "-v"], cwd=REPO,
        env=dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1"),
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )

    def read() -> None:
        for line in process.stdout:
            printed.append((time.perf_counter() - started, line.rstrip()))

    threading.Thread(target=read, daemon=True).start()
    trace: list[tuple[float, float]] = []
    report: dict = {"tabs": tabs, "load_average_before": os.getloadavg()}

    def lines(pattern: str) -> list[str]:
        return [line for _, line in printed if re.search(pattern, line)]

    def wait_for(count: int, pattern: str) -> None:
        while len(lines(pattern)) < count:
            if process.poll() is not None or time.perf_counter() - started > timeout:
                raise RuntimeError(f"the explorer did not log {pattern!r} {count} times:\n" + "\n".join(l for _, l in printed))
            time.sleep(0.05)

    async def main() -> None:
        async with async_playwright() as playwright:
            browser = await playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            try:
                wait_for(1, r"iag-explore: ready")
                await asyncio.sleep(1.0)
                report["ready"] = {**memory_mb(process.pid), "smaps_rollup": rollup_mb(process.pid)}
                opened = []
                for i in range(tabs):
                    context = await browser.new_context(viewport={"width": 900, "height": 640})
                    tab = Tab(await context.new_page())
                    await tab.page.goto(f"http://127.0.0.1:{port}/")
                    while len(lines(r"first update pass in")) < i + 1:
                        if process.poll() is not None or time.perf_counter() - started > timeout:
                            raise RuntimeError("a tab got no first grounding")
                        await asyncio.sleep(0.05)
                    await tab.page.wait_for_function("document.body.innerText.includes('Heatmap')", polling=100)
                    opened.append(tab)
                await asyncio.sleep(1.0)
                report["tabs_connected"] = {**memory_mb(process.pid), "smaps_rollup": rollup_mb(process.pid)}
                trips: dict[str, list[float]] = {action: [] for action in ACTIONS}
                unanswered: list[str] = []
                begun = time.monotonic()
                deadline = begun + seconds

                async def sample() -> None:
                    while time.monotonic() < deadline:
                        trace.append((round(time.monotonic() - begun, 1), memory_mb(process.pid)["rss"]))
                        await asyncio.sleep(1.0)

                async def drive(tab: Tab, client: int) -> None:
                    step = 0
                    while time.monotonic() < deadline:
                        action = ACTIONS[(step + client) % len(ACTIONS)]
                        since = time.perf_counter()
                        await act(tab, action, 1000 * client + step)
                        seconds_taken = await tab.answer(since)
                        if seconds_taken is None:
                            unanswered.append(f"tab {client}: {action}")
                        else:
                            trips[action].append(seconds_taken)
                        step += 1

                await asyncio.gather(sample(), *(drive(tab, k) for k, tab in enumerate(opened)))
                report["driven_s"] = round(time.monotonic() - begun, 1)
                report["end"] = {**memory_mb(process.pid), "smaps_rollup": rollup_mb(process.pid)}
                report["largest_mappings"] = largest_mappings(process.pid)
                report["actions"] = {action: len(times) for action, times in trips.items()}
                report["unanswered"] = unanswered
                report["round_trip_ms"] = {"all": summary_ms([t for times in trips.values() for t in times]),
                                           **{action: summary_ms(times) for action, times in trips.items()}}
                report["page_errors"] = [error for tab in opened for error in tab.errors]
            finally:
                await browser.close()

    try:
        asyncio.run(main())
    finally:
        process.terminate()
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            process.kill()
    encodings = [float(m.group(1)) for line in lines(r"encoded ") if (m := re.search(r"in (\d+) ms", line))]
    report["explorer_encoding_ms"] = summary_ms([ms / 1000 for ms in encodings])
    report["explorer_warnings"] = [line for _, line in printed if line.startswith(("WARNING", "ERROR", "Traceback"))]
    rss = [value for _, value in trace]
    report["rss_mb"] = {
        "ready_no_tab": report["ready"]["rss"],
        "tabs_connected": report["tabs_connected"]["rss"],
        "peak_sampled": max(rss) if rss else None,
        "peak_hwm": report["end"]["peak_hwm"],
        "end": report["end"]["rss"],
    }
    report["rss_trace"] = trace
    report["load_average_after"] = os.getloadavg()
    return report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="how long the tabs are driven")
    parser.add_argument("--tabs", type=int, default=5)
    parser.add_argument("--timeout", type=float, default=180.0, help="seconds the start-up and the tabs' connection may take")
    args = parser.parse_args()
    print(json.dumps(run(args.seconds, args.tabs, args.timeout + args.seconds), indent=1))


if __name__ == "__main__":
    main()
