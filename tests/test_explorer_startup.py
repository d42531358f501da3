"""``iag-explore`` serves its page before the models load: the loading screen, the hand-over, errors.

The command runs as a subprocess where its exit status and messages are
checked; the loading screen and the hand-over to the full GUI run in this
process, in their stages (server, then loading), so that the browser is
connected while the models load by construction, not by a race. Speed is
measured by ``benchmarks/startup.py``, not here.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import iag
from iag.errors import CheckpointError, DatasetError

from explorer.catalog import DatasetCatalog
from explorer.colors import heat_colors
from explorer.launch import check_paths, load_app
from explorer.server import DEFAULT_CHECKPOINT, DEFAULT_DATA, open_server, server_url
from explorer.loading import LoadingScreen

from test_explorer_browser import wait_for, wait_settled

from conftest import REPO


def run_command(*argv: str, timeout: float = 180.0) -> subprocess.CompletedProcess:
    """``python -m explorer ARGV`` in a fresh process, as a user starts ``iag-explore``."""
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    return subprocess.run(
        [sys.executable, "-m", "explorer", "--port", "0", *argv], cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout
    )


def library_message(load) -> str:
    """What the command prints for an error of the library: ``iag-explore: error: `` and the error."""
    with pytest.raises((CheckpointError, DatasetError)) as info:
        load()
    return f"iag-explore: error: {info.value}"


def test_the_command_module_imports_neither_torch_nor_matplotlib():
    code = "import sys, explorer.launch; print(sorted(m for m in ('torch', 'torchvision', 'matplotlib') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)),
                         capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_import_iag_is_light_and_its_names_are_the_modules_own():
    code = "import sys, iag; print(sorted(m for m in ('torch', 'torchvision') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)),
                         capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
    from iag import inference
    from iag.network import checkpoint, model

    homes = {"load_model": checkpoint, "save_checkpoint": checkpoint, "Grounder": inference, "Grounding": inference,
             "PreparedCloud": inference, "PreparedImage": inference, "IAG": model, "IAGConfig": model,
             "IAGOutput": model, "PointEncoding": model}
    for name in iag.__all__:
        assert name in dir(iag), name
        if name in homes:
            assert getattr(iag, name) is getattr(homes[name], name), name
    with pytest.raises(AttributeError, match="no attribute 'Grounderr'"):
        _ = iag.Grounderr


def test_early_checks_give_the_loaders_own_messages(tmp_path):
    missing, folder = tmp_path / "missing.pt", tmp_path / "a_folder.pt"
    folder.mkdir()
    for path in (missing, folder):
        with pytest.raises(CheckpointError) as early:
            check_paths(None, [path])
        assert f"iag-explore: error: {early.value}" == library_message(lambda: iag.load_model(path))
    with pytest.raises(DatasetError) as early:
        check_paths(tmp_path / "nope", [DEFAULT_CHECKPOINT])
    assert f"iag-explore: error: {early.value}" == library_message(lambda: DatasetCatalog.scan(tmp_path / "nope", "Seen"))
    check_paths(DEFAULT_DATA, [DEFAULT_CHECKPOINT])  # the bundled assets pass


def test_bad_paths_fail_before_serving(tmp_path):
    missing = tmp_path / "missing.pt"
    done = run_command("--checkpoint", str(missing))
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.strip() == library_message(lambda: iag.load_model(missing))
    assert "open http" not in done.stdout  # nothing was served

    done = run_command("--data", str(tmp_path / "nope"))
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.strip() == library_message(lambda: DatasetCatalog.scan(tmp_path / "nope", "Seen"))
    assert "open http" not in done.stdout


def test_files_found_bad_while_loading_end_the_command_with_their_message(tmp_path):
    broken = tmp_path / "broken.pt"
    broken.write_bytes(b"these are not weights")
    done = run_command("--checkpoint", str(broken))
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.strip() == library_message(lambda: iag.load_model(broken))
    assert "iag-explore: open http://127.0.0.1:" in done.stdout and "ready" not in done.stdout  # served, never ready

    empty = tmp_path / "empty"
    empty.mkdir()
    done = run_command("--data", str(empty))
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.strip() == library_message(lambda: DatasetCatalog.scan(empty, "Seen"))


def page_text(page) -> str:
    return page.evaluate("document.body.innerText")


@pytest.mark.browser
@pytest.mark.timeout(120)
@pytest.mark.usefixtures("app_threads")
def test_a_tab_open_while_loading_gets_the_heatmap_without_a_reload(page):
    server = open_server(port=0)
    app = None
    try:
        loading = LoadingScreen(server, "loading model demo_model")
        page.goto(server_url(server))
        wait_for(lambda: "loading model demo_model" in page_text(page), what="the loading screen")
        assert loading.tabs == 1 and page.locator(".mantine-Progress-root").count() == 1
        page.evaluate("window.openedBeforeLoading = true")  # gone if the page reloads

        app = load_app(server, loading, DEFAULT_DATA, "Seen", [DEFAULT_CHECKPOINT], "cpu", threads=1)
        session = wait_for(lambda: next(iter(app.sessions.values()), None), what="the tab's session")
        wait_settled(session, lambda: session.state.result is not None, "the first grounding")
        # The tab was given the heatmap of its first sample, in the paper's colours.
        shown = np.asarray(session.view.prediction.colors)
        np.testing.assert_array_equal(shown, heat_colors(session.state.result.grounding.heatmap))
        wait_for(lambda: "Heatmap" in page_text(page) and "loading model" not in page_text(page), what="the full GUI")
        assert page.evaluate("window.openedBeforeLoading") is True
        assert loading.tabs == 0 and page.locator(".mantine-Progress-root").count() == 0
        # The bundled model's object gate reads the class from the cloud and the photo: the top line says both,
        # one click away (after the answer).
        grounding = session.state.result.grounding
        (cloud, _), (photo, _) = grounding.cloud_classes[0], grounding.photo_classes[0]
        page.get_by_text("why: the object").first.click()
        wait_for(lambda: "the object reads as" in page_text(page) and f"the cloud alone {cloud}" in page_text(page)
                 and f"the photo alone {photo}" in page_text(page), what="the object gate's line")
        # The Heatmap tab shows the crop the photo reading sees.
        page.get_by_role("tab", name="Heatmap").click()
        wait_for(lambda: "what the photo's class reading sees" in page_text(page), what="the photo reading's crop")

        # A tab opened now gets the GUI at once, never the loading screen.
        other = page.context.new_page()
        other.goto(app.url)
        second = wait_for(lambda: [s for s in app.sessions.values() if s is not session], what="the second tab")[0]
        wait_settled(second, lambda: second.state.result is not None, "the second tab's grounding")
        wait_for(lambda: "Heatmap" in page_text(other), what="the second tab's GUI")
        assert loading.tabs == 0 and "loading model" not in page_text(other)
    finally:
        (app.stop() if app is not None else server.stop())


@pytest.mark.browser
@pytest.mark.timeout(120)
@pytest.mark.usefixtures("app_threads")
def test_a_loading_error_is_shown_in_the_open_tab(page, tmp_path):
    broken = tmp_path / "broken.pt"
    broken.write_bytes(b"these are not weights")
    server = open_server(port=0)
    try:
        loading = LoadingScreen(server, "loading model broken")
        page.goto(server_url(server))
        wait_for(lambda: "loading model broken" in page_text(page), what="the loading screen")
        with pytest.raises(CheckpointError) as info:
            load_app(server, loading, DEFAULT_DATA, "Seen", [broken], "cpu", threads=1)
        loading.fail(str(info.value))
        wait_for(lambda: "could not start" in page_text(page), what="the error on the page")
        assert str(info.value) in page_text(page) and "broken.pt: not a PyTorch checkpoint" in page_text(page)
    finally:
        server.stop()
