"""Shared paths and fixtures: the repository's and ../shared's folders, torch thread counts, and headless
Chromium through Playwright's sync API.

Tests that read ../shared (the real PIAD samples, the real validation photos, the published network's
spec) skip with the reason where it is absent. Tests import the paths as ``from conftest import SAMPLES``.

Browser tests are marked ``browser``; they skip (with the reason) where
Debian's Chromium (``/usr/bin/chromium``, see scripts/setup.sh) or Playwright
is missing.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
ASSETS = REPO / "assets"  # the bundled SynthPIAD subset and demo model
SHARED = REPO.parent / "shared"
SAMPLES = SHARED / "piad_samples"  # four real PIAD files: a check, never training data
REAL_DEV = SHARED / "real_dev"  # real photos for choosing between models
SPEC = SHARED / "spec"  # the published network's reference and state-dict manifest

CHROMIUM = Path("/usr/bin/chromium")
# Software WebGL (SwiftShader) lets viser's three.js scene render without a GPU.
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
    "--disable-sync",
    "--enable-unsafe-swiftshader",
]


@pytest.fixture(scope="module")
def one_thread():
    """One torch thread for a module: two threads on a shared 2-core machine are slower than one."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def app_threads():
    """Torch threads as the app sets them (explorer.server.default_threads) for a module, restored afterwards."""
    from explorer.server import default_threads

    before = torch.get_num_threads()
    torch.set_num_threads(default_threads())
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def browser():
    """One headless Chromium for the whole run."""
    if not CHROMIUM.exists():
        pytest.skip(f"Chromium is not installed at {CHROMIUM} (apt-get install chromium)")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    with sync_api.sync_playwright() as playwright:
        chromium = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield chromium
        finally:
            chromium.close()


@pytest.fixture
def page(browser):
    """A fresh page (its own context) of 1400x900 CSS pixels, closed after the test."""
    context = browser.new_context(viewport={"width": 1400, "height": 900})
    try:
        yield context.new_page()
    finally:
        context.close()
