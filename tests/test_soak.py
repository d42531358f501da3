"""Soak: 5 browser clients grounding and uploading at once on a loopback explorer, for a bounded time.

One headless Chromium with 5 contexts (5 independent tabs, each its own
explorer session), driven concurrently through Playwright's async API for
``IAG_SOAK_SECONDS`` (default 60). Each client loops: pick another dataset
image, toggle the subject box, upload an image or upload a point cloud,
then wait until the server has grounded that change, and go on; so the
server always has up to 5 requests in hand. Then:

- the server logged no warning or error and printed no traceback; no tab got
  an error notification or a page error, and none disconnected;
- every tab ends idle on a current grounding whose colours are what its
  browser was sent (nothing lost or stale);
- the server's memory in use (resident after a garbage collection and
  ``malloc_trim``) grew by less than :data:`MAX_LIVE_GROWTH_MB`, its resident
  memory by less than :data:`MAX_RSS_GROWTH_MB` (glibc keeps freed heap for
  reuse); :func:`test_memory_is_bounded_by_the_caches` shows, without a
  browser, that memory levels off once the LRU caches are full;
- the server's own time of every grounding (``ExplorerContext.ground``: the
  forward pass and the spread to all points; also with the wait for the
  network lock) gives p50 / p95, printed with the other figures
  ("soak: ..."); with ``IAG_SOAK_REPORT=PATH`` also as JSON.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import gc
import json
import logging
import os
import statistics
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from explorer.app import create_app
from explorer.server import default_threads
from explorer.colors import heat_colors
from explorer.session import ClientSession

from test_explorer_state import build_small_checkpoint, build_tiny_tree

from conftest import REPO

sys.path.insert(0, str(REPO / "benchmarks"))
# The uploads and the percentile of the memory benchmark, which drives the explorer with the same actions.
from explorer_memory import cloud_upload, percentile, png_upload  # noqa: E402

pytestmark = pytest.mark.slow  # the long tier: pytest -m slow

SOAK_SECONDS = float(os.environ.get("IAG_SOAK_SECONDS", "60") or 60)
CLIENTS = 5
MAX_LIVE_GROWTH_MB = 150.0  # memory in use (after gc and malloc_trim): the LRU caches filling, nothing else
MAX_RSS_GROWTH_MB = 600.0  # resident memory as the OS sees it: also freed heap that glibc keeps for reuse
IMAGES = ("Img_Test_Bag_lift_1", "Img_Test_Chair_sit_1")


def rss_mb(*, trim: bool = False) -> float:
    """This process's resident memory (the explorer server runs in it), in MB, after a garbage collection.

    With ``trim``, glibc first returns the free heap it keeps to the system
    (``malloc_trim``), so that what remains is memory in use.
    """
    gc.collect()
    if trim:
        with contextlib.suppress(OSError, AttributeError):  # not glibc: nothing to trim
            ctypes.CDLL("libc.so.6").malloc_trim(0)
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise AssertionError("no VmRSS in /proc/self/status")


class ServerLog(logging.Handler):
    """Every warning or error any logger of the server process emits (warnings.warn included)."""

    def __init__(self):
        super().__init__(level=logging.WARNING)
        self.records: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(f"{record.name}: {record.getMessage()}")


@pytest.fixture
def soak_app(tmp_path):
    threads = torch.get_num_threads()
    torch.set_num_threads(default_threads())
    tree = build_tiny_tree(tmp_path / "piad")
    checkpoint = build_small_checkpoint(tmp_path / "small.pt")
    app = create_app(tree, "Seen", [checkpoint], host="127.0.0.1", port=0)
    try:
        yield app
    finally:
        app.stop()
        torch.set_num_threads(threads)


ACTIONS = ("image", "boxes", "image upload", "image", "boxes", "cloud upload")


async def drive(page, session: ClientSession, client: int, deadline: float, record: dict) -> None:
    """One browser client: actions until ``deadline`` (monotonic), each awaited until the server has grounded it."""
    step = 0
    while time.monotonic() < deadline:
        action = ACTIONS[(step + client) % len(ACTIONS)]
        k = 1000 * client + step
        updates = session.updates
        started = time.perf_counter()
        if action == "image":
            await page.get_by_role("tab", name="Input").click()
            images = page.get_by_role("combobox", name="Image", exact=True)
            other = IMAGES[1] if await images.input_value() == IMAGES[0] else IMAGES[0]  # the same one changes nothing
            await images.click()
            await page.get_by_role("option", name=other, exact=True).click()
        elif action == "boxes":
            await page.get_by_role("tab", name="Boxes").click()
            await page.get_by_role("checkbox").first.click()  # the subject box off / on
        elif action == "image upload":
            await page.get_by_role("tab", name="Input").click()
            await page.locator("input[type=file]").first.set_input_files(
                files=[{"name": f"photo_{k}.png", "mimeType": "image/png", "buffer": png_upload(k)}]
            )
        else:
            await page.get_by_role("tab", name="Input").click()
            await page.locator("input[type=file]").nth(1).set_input_files(
                files=[{"name": f"scan_{k}.npy", "mimeType": "application/octet-stream", "buffer": cloud_upload(k)}]
            )
        # The change is in when the server has run an update pass after it and the tab is idle on a current grounding.
        limit = time.monotonic() + 60
        while not (session.updates > updates and session.wait_idle(0) and session.state.is_current):
            if time.monotonic() > limit:
                raise AssertionError(f"client {client}: {action} was not grounded within 60 s")
            await asyncio.sleep(0.02)
        record["round_trips"].append(time.perf_counter() - started)
        record["actions"][action] += 1
        step += 1


def run_clients(app, seconds: float, timings: list) -> dict:
    """Connect 5 tabs, then drive them concurrently for ``seconds``; what happened, measured.

    ``timings`` is the list the server appends each grounding's timing to.
    """
    from playwright.async_api import async_playwright

    from conftest import CHROMIUM, CHROMIUM_ARGS

    record = {"round_trips": [], "actions": dict.fromkeys(ACTIONS, 0), "page_errors": [], "rss": []}

    async def main() -> None:
        async with async_playwright() as playwright:
            browser = await playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
            try:
                pages, sessions = [], []
                for _ in range(CLIENTS):
                    context = await browser.new_context(viewport={"width": 900, "height": 640})
                    page = await context.new_page()
                    page.on("pageerror", lambda error: record["page_errors"].append(str(error)))
                    before = set(app.sessions)
                    await page.goto(f"http://127.0.0.1:{app.port}/")
                    limit = time.monotonic() + 60
                    while not (new := sorted(set(app.sessions) - before)):
                        assert time.monotonic() < limit, "a tab did not connect"
                        await asyncio.sleep(0.05)
                    session = app.session(new[0])
                    while not (session.state.is_current and session.wait_idle(0)):
                        assert time.monotonic() < limit, "a tab did not ground its first sample"
                        await asyncio.sleep(0.05)
                    pages.append(page)
                    sessions.append(session)
                record["sessions"] = sessions
                record["live_start"] = rss_mb(trim=True)
                record["rss"].append((0.0, rss_mb()))
                record["groundings_before"] = len(timings)
                started = time.monotonic()

                async def sample_memory() -> None:
                    while time.monotonic() - started < seconds:
                        await asyncio.sleep(5.0)
                        record["rss"].append((time.monotonic() - started, rss_mb()))

                deadline = started + seconds
                await asyncio.gather(sample_memory(), *(drive(p, s, k, deadline, record) for k, (p, s) in enumerate(zip(pages, sessions))))
                record["seconds"] = time.monotonic() - started
                record["shown"] = [np.asarray(s.view.prediction.colors).copy() for s in sessions]
                record["connected"] = len(app.sessions)
                record["rss_end"] = rss_mb()
                record["live_end"] = rss_mb(trim=True)
            finally:
                await browser.close()

    outcome: list[BaseException] = []

    def thread() -> None:
        try:
            asyncio.run(main())
        except BaseException as exc:  # noqa: BLE001 - re-raised in the test's thread
            outcome.append(exc)

    worker = threading.Thread(target=thread, name="soak-clients")
    worker.start()
    worker.join(seconds + 240)
    assert not worker.is_alive(), "the clients did not stop by themselves"
    if outcome:
        raise outcome[0]
    return record


@pytest.mark.browser
@pytest.mark.timeout(int(SOAK_SECONDS) + 300)
def test_five_clients_grounding_and_uploading(soak_app, capsys, request, monkeypatch):
    pytest.importorskip("playwright.async_api", reason="playwright is not installed")
    from conftest import CHROMIUM

    if not CHROMIUM.exists():
        pytest.skip(f"Chromium is not installed at {CHROMIUM}")
    app = soak_app
    # The server's own timing of every grounding: (seconds of the forward and spread, seconds with the lock wait).
    timings: list[tuple[float, float]] = []
    real_ground = app.context.ground

    def timed_ground(*args, **kwargs):
        started = time.perf_counter()
        result, seconds = real_ground(*args, **kwargs)
        timings.append((seconds, time.perf_counter() - started))
        return result, seconds

    monkeypatch.setattr(app.context, "ground", timed_ground)
    errors_shown: list[str] = []
    real_notify = ClientSession.notify

    def notify(self, title, body, *, error=False):
        if error:
            errors_shown.append(f"{title}: {body}")
        return real_notify(self, title, body, error=error)

    monkeypatch.setattr(ClientSession, "notify", notify)
    server_log = ServerLog()
    logging.getLogger().addHandler(server_log)
    logging.captureWarnings(True)
    thread_errors: list[str] = []
    monkeypatch.setattr(threading, "excepthook", lambda args: thread_errors.append(f"{args.thread}: {args.exc_value!r}"))
    try:
        record = run_clients(app, SOAK_SECONDS, timings)
        # Every tab settled on a current grounding, and shows it.
        for session, shown in zip(record["sessions"], record["shown"]):
            state = session.state
            assert state.is_current and state.problem is None, state.problem
            np.testing.assert_array_equal(shown, heat_colors(state.result.grounding.heatmap))
        assert record["connected"] == CLIENTS  # nobody was dropped
    finally:
        logging.getLogger().removeHandler(server_log)
        logging.captureWarnings(False)
    printed = capsys.readouterr()

    rss_start, rss_end = record["rss"][0][1], record["rss_end"]
    live_start, live_end = record["live_start"], record["live_end"]
    groundings = timings[record["groundings_before"]:]
    forward = [t for t, _ in groundings]
    with_lock = [w for _, w in groundings]
    trips = record["round_trips"]
    report = {
        "clients": CLIENTS,
        "seconds": round(record["seconds"], 1),
        "browser_actions": len(trips),
        "actions": record["actions"],
        "groundings": len(groundings),
        "grounding_ms": {"p50": round(1000 * statistics.median(forward), 1), "p95": round(1000 * percentile(forward, 0.95), 1)},
        "grounding_with_lock_wait_ms": {"p50": round(1000 * statistics.median(with_lock), 1),
                                        "p95": round(1000 * percentile(with_lock, 0.95), 1)},
        "action_to_grounded_ms": {"p50": round(1000 * statistics.median(trips), 1), "p95": round(1000 * percentile(trips, 0.95), 1)},
        "rss_mb": {"start": round(rss_start, 1), "end": round(rss_end, 1), "max": round(max(r for _, r in record["rss"]), 1),
                   "growth": round(rss_end - rss_start, 1)},
        "live_mb": {"start": round(live_start, 1), "end": round(live_end, 1), "growth": round(live_end - live_start, 1)},
        "torch_threads": torch.get_num_threads(),
    }
    line = (
        f"soak: {CLIENTS} clients, {report['seconds']} s, {len(trips)} browser actions, {len(groundings)} groundings; "
        f"grounding p50 {report['grounding_ms']['p50']} ms, p95 {report['grounding_ms']['p95']} ms "
        f"(with the lock wait p50 {report['grounding_with_lock_wait_ms']['p50']} ms, "
        f"p95 {report['grounding_with_lock_wait_ms']['p95']} ms; action to grounded p50 "
        f"{report['action_to_grounded_ms']['p50']} ms, p95 {report['action_to_grounded_ms']['p95']} ms); "
        f"RSS {report['rss_mb']['start']} -> {report['rss_mb']['end']} MB (max {report['rss_mb']['max']}), "
        f"in use {report['live_mb']['start']} -> {report['live_mb']['end']} MB"
    )
    capture = request.config.pluginmanager.get_plugin("capturemanager")
    reporter = request.config.pluginmanager.get_plugin("terminalreporter")
    if reporter is not None and capture is not None:
        with capture.global_and_fixture_disabled():
            reporter.write_line("")
            reporter.write_line(line)
    if os.environ.get("IAG_SOAK_REPORT"):
        Path(os.environ["IAG_SOAK_REPORT"]).write_text(json.dumps({**report, "rss_trace": record["rss"]}, indent=1) + "\n")

    assert server_log.records == [], server_log.records
    assert "Traceback" not in printed.err and "Task failed" not in printed.err, printed.err[-3000:]
    assert thread_errors == [] and errors_shown == [] and record["page_errors"] == [], (thread_errors, errors_shown, record["page_errors"])
    # The load really held: every kind of action ran (in a run of some length), each one grounded.
    assert SOAK_SECONDS < 20 or all(count > 0 for count in record["actions"].values()), record["actions"]
    assert len(groundings) >= len(trips) > 0
    assert live_end - live_start < MAX_LIVE_GROWTH_MB, line
    assert rss_end - rss_start < MAX_RSS_GROWTH_MB, line


def test_memory_is_bounded_by_the_caches(tmp_path):
    """Many uploads through one session: once the LRU caches are full, resident memory stops growing."""
    import iag
    from iag.inference import Grounder

    from explorer.context import ExplorerContext
    from explorer.state import ExplorerState
    from explorer.uploads import read_cloud_upload, read_image_upload

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        grounder = Grounder(iag.load_model(build_small_checkpoint(tmp_path / "small.pt")))
        context = ExplorerContext({"small": grounder}, None, cache_size=8)
        state = ExplorerState(context)
        trace = []
        for k in range(120):
            state.set_image(read_image_upload(png_upload(k), f"photo_{k}.png"))
            state.set_cloud(read_cloud_upload(cloud_upload(k), f"scan_{k}.npy", context.upload_key(f"scan_{k}.npy")))
            assert state.ground() is not None
            if k % 20 == 19:
                trace.append(rss_mb(trim=True))
    finally:
        torch.set_num_threads(threads)
    # 40 uploads fill the 8-entry caches many times over; the next 80 leave memory where it was.
    assert max(trace[1:]) - trace[1] < 40.0, trace
