"""viser's private parts the explorer relies on (explorer/viser_private.py): this fails loudly if viser changes them."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import viser

from explorer import viser_icons, viser_private
from explorer.upload_guard import UploadGuard

from conftest import REPO


@pytest.fixture()
def server():
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield server
    server.stop()


def test_the_private_upload_parts_are_there(server):
    handlers = viser_private.upload_handlers(server)
    assert isinstance(handlers.states, dict) and callable(handlers.start) and callable(handlers.part)
    # The message types carry the fields the guard reads.
    start_fields = set(viser_private.FileTransferStartUpload.__dataclass_fields__)
    part_fields = set(viser_private.FileTransferPart.__dataclass_fields__)
    assert {"size_bytes", "part_count", "filename", "transfer_uuid"} <= start_fields, start_fields
    assert {"transfer_uuid", "content"} <= part_fields, part_fields
    guard = UploadGuard(server, 1000, lambda *args: None)
    assert guard.in_flight() == 0


def test_a_missing_private_part_is_named(server, monkeypatch):
    monkeypatch.delattr(type(server.gui), "_handle_file_transfer_part", raising=False)
    monkeypatch.delattr(server.gui, "_handle_file_transfer_part", raising=False)
    with pytest.raises(RuntimeError, match=r"_handle_file_transfer_part.*viser 1\.1\.1"):
        viser_private.upload_handlers(server)


def test_viser_reads_the_same_icons_through_the_open_archive():
    viser_icons.install()
    viser_icons.install()  # idempotent
    readers = viser_private.icon_readers()
    reader = readers.current[0]
    assert isinstance(reader, viser_icons.IconArchive) and all(r is reader for r in readers.current), readers.current
    assert readers.original is not reader and not isinstance(readers.original, viser_icons.IconArchive)
    for name in ("photo", "flame", "grid-dots", "download"):
        assert reader(name) == readers.original(name) and reader(name).lstrip().startswith("<svg")


def test_a_gui_icon_is_read_through_the_swapped_reader(server):
    readers = viser_private.icon_readers()
    asked = []
    try:
        readers.replace(lambda name: asked.append(name) or readers.original(name))
        server.gui.add_button("Go", icon=viser.Icon.FLAME)
        assert asked == ["flame"]
    finally:
        readers.replace(readers.current[0])


def test_a_missing_icon_part_is_named(monkeypatch):
    monkeypatch.delattr("viser._gui_handles.svg_from_icon")
    with pytest.raises(RuntimeError, match=r"viser\._gui_handles\.svg_from_icon.*viser 1\.1\.1"):
        viser_private.icon_readers()
    viser_icons.install()  # the explorer still starts, with viser's own reader


def test_only_viser_private_touches_viser_internals():
    for path in sorted(REPO.joinpath("explorer").rglob("*.py")):
        if path.name == "viser_private.py":
            continue
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("viser"):
                assert not node.module.startswith("viser._") and not any(a.name.startswith("_") for a in node.names), (
                    f"{path.relative_to(REPO)}:{node.lineno} imports a private part of viser")
            if isinstance(node, ast.Attribute) and node.attr in ("_websock_interface", "_current_file_upload_states",
                                                                 "_handle_file_transfer_start", "_handle_file_transfer_part",
                                                                 "svg_from_icon", "ICONS_DIR"):
                raise AssertionError(f"{path.relative_to(REPO)}:{node.lineno} reads viser's {node.attr}")
