"""Security and faults: uploads and caps, files written, checkpoints with code, the network, a full or read-only disk.

- Uploads: a file name from the browser only labels the upload (never
  opened, never written); bytes, pixels (decompression bombs), unpacked
  array bytes and mesh element counts are refused before the data is
  decoded or loaded whole; an upload declaring more than 20 MB, or sending
  more than it declared, is refused before viser buffers it.
- Files: the explorer writes nothing; the command lines write their outputs
  (atomically) and nothing else. Every file operation is observed through
  Python's audit events (``open``, ``os.rename``, ``os.mkdir``, ...).
- Checkpoints: only ``torch.load(weights_only=True)``; a checkpoint carrying
  pickled code is refused with a clear message through every entry point,
  and its code never runs (a marker file it would create never appears).
- Network: loopback by default, a warning otherwise, and the HTTP server
  returns nothing but the app's own static files, whatever the path.
- Training faults: a disk that fills up mid-run gives a clear error and
  keeps the previous checkpoint, from which the run resumes once there is
  space again; an unwritable run folder is refused before any work. (A
  SIGKILL during a checkpoint write and Ctrl-C: tests/test_train.py.)
"""

from __future__ import annotations

import ast
import asyncio
import contextlib
import errno
import hashlib
import inspect
import io
import json
import os
import shutil
import socket
import struct
import subprocess
import sys
import time
import tracemalloc
import zipfile
import zlib
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image, ImageFile

import iag
import iag.data.io as iag_io
import iag.data.io.clouds as clouds_io
import iag.train
import iag.train.loop
import iag.train.run_files
from iag.network.checkpoint import read_checkpoint
from iag.errors import CheckpointError, FileFormatError, InputError
from iag.inference import Grounder
from iag.data.io import read_cloud
from iag.network.model import IAG

from explorer.panels.uploads import build_uploads_panel
from explorer.context import ExplorerContext
from explorer.state import ExplorerState
from explorer.uploads import read_cloud_upload, read_image_upload

from test_explorer_state import SMALL_CONFIG, build_small_checkpoint
from test_train import SMALL, SMALL_FLAGS, make_tiny_piad

from conftest import REPO


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    return build_small_checkpoint(tmp_path_factory.mktemp("model") / "small.pt")


@pytest.fixture(scope="module")
def context(checkpoint) -> ExplorerContext:
    return ExplorerContext({"small": Grounder(iag.load_model(checkpoint))}, None)


def png(size: tuple[int, int], colour=(200, 30, 30)) -> bytes:
    buffer = io.BytesIO()
    Image.new("RGB", size, colour).save(buffer, format="PNG")
    return buffer.getvalue()


# ------------------------------------------------------------------ watching file operations


WRITE_FLAGS = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_APPEND | os.O_TRUNC
CHANGING_EVENTS = {"os.rename", "os.remove", "os.rmdir", "os.mkdir", "os.truncate", "os.symlink", "os.link",
                   "os.chmod", "shutil.copyfile", "shutil.rmtree"}


class FileActivity:
    """What Python opened and changed on disk while :meth:`watch` was active (audit events)."""

    def __init__(self):
        self.active = False
        self.opened: list[str] = []
        self.written: list[tuple[str, str]] = []  # (event, path)

    def hook(self, event: str, args: tuple) -> None:
        if not self.active:
            return
        if event == "open":
            path, _, flags = args
            if isinstance(path, int):
                return  # an already open descriptor
            self.opened.append(os.fsdecode(path))
            if flags & WRITE_FLAGS:
                self.written.append((event, os.fsdecode(path)))
        elif event in CHANGING_EVENTS and args and isinstance(args[0], (str, bytes, os.PathLike)):
            self.written.append((event, os.fsdecode(args[0])))
            if event in ("os.rename", "shutil.copyfile") and len(args) > 1:
                self.written.append((event, os.fsdecode(args[1])))

    @contextlib.contextmanager
    def watch(self):
        self.opened.clear()
        self.written.clear()
        self.active = True
        try:
            yield self
        finally:
            self.active = False


@pytest.fixture(scope="session")
def file_activity() -> FileActivity:
    # An audit hook cannot be removed; it stays inert outside `watch()`.
    activity = FileActivity()
    sys.addaudithook(activity.hook)
    return activity


def tree_snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


# ------------------------------------------------------------------ uploads


class FakeButton:
    """The part of viser's upload button the uploads panel uses."""

    def __init__(self):
        self.handlers = []
        self.value = None

    def on_upload(self, handler):
        self.handlers.append(handler)
        return handler

    def upload(self, content: bytes, name: str) -> None:
        self.value = mock.Mock(content=content, name=name)
        self.value.name = name  # Mock(name=...) names the mock itself
        for handler in self.handlers:
            handler(mock.Mock(client=object()))


class FakeGui:
    def __init__(self):
        self.buttons: list[FakeButton] = []

    def add_folder(self, label):
        return contextlib.nullcontext()

    def add_markdown(self, text):
        return mock.Mock()

    def add_upload_button(self, label, **kwargs):
        self.buttons.append(FakeButton())
        return self.buttons[-1]


class FakeSession:
    """What the panels read of a ClientSession, without a browser: its state, notifications and changes."""

    def __init__(self, context: ExplorerContext):
        self.context = context
        self.state = ExplorerState(context)
        self.notes: list[tuple[str, str, bool]] = []
        self.changes: list[tuple[str, ...]] = []

    def notify(self, title: str, body: str, *, error: bool = False) -> None:
        self.notes.append((title, body, error))

    def changed(self, *changes: str) -> None:
        self.changes.append(changes)


def cloud_bytes(points: np.ndarray) -> bytes:
    header = f"ply\nformat ascii 1.0\nelement vertex {len(points)}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    return (header + "".join(" ".join(repr(float(v)) for v in p) + "\n" for p in points)).encode()


HOSTILE_NAMES = [
    "../../etc/passwd{suffix}",
    "/etc/passwd{suffix}",
    "..\\..\\etc\\passwd{suffix}",
    "C:\\Windows\\System32\\passwd{suffix}",
    "a/../../../decoy{suffix}",
    "~/.ssh/passwd{suffix}",
    "%2e%2e%2f%2e%2e%2fetc%2fpasswd{suffix}",
    "passwd\x00{suffix}",
    "x" * 5000 + "{suffix}",
]


@pytest.mark.parametrize("template", HOSTILE_NAMES)
def test_upload_names_are_only_labels(template, context, tmp_path, monkeypatch, file_activity):
    """Uploads named like paths to real files: the uploaded bytes are used, the named files never touched."""
    work = tmp_path / "work"
    (work / "a" / "b").mkdir(parents=True)
    (work / "etc").mkdir()
    monkeypatch.chdir(work / "a" / "b")  # '../../etc/passwd.png' names work/etc/passwd.png from here
    decoy_image, decoy_cloud = png((50, 40), (0, 0, 255)), cloud_bytes(np.full((5, 3), 9.0))
    for folder in (work / "etc", work):
        (folder / "passwd.png").write_bytes(decoy_image)
        (folder / "decoy.png").write_bytes(decoy_image)
        (folder / "passwd.ply").write_bytes(decoy_cloud)
        (folder / "decoy.ply").write_bytes(decoy_cloud)
    before = tree_snapshot(tmp_path)
    points = np.random.default_rng(0).normal(size=(40, 3)).astype(np.float32)

    session = FakeSession(context)
    gui = FakeGui()
    build_uploads_panel(gui, session)
    image_button, cloud_button = gui.buttons
    with file_activity.watch() as seen:
        image_button.upload(png((24, 16)), template.format(suffix=".png"))
        cloud_button.upload(cloud_bytes(points), template.format(suffix=".ply"))
        session.state.ground()
    assert [note for note in session.notes if note[2]] == [], session.notes
    state = session.state
    assert state.image.size == (24, 16) and state.image.source == "upload"  # the upload, not the decoy
    np.testing.assert_array_equal(state.cloud.points, points)
    assert state.result is not None and state.result.grounding.heatmap.shape == (40,)
    # Labels are one printable path component, never a path.
    for label in (state.image.name, state.cloud.name):
        assert "/" not in label and "\\" not in label and "\x00" not in label and len(label) <= 60
    assert seen.written == [], f"the upload wrote files: {seen.written}"
    touched = [p for p in seen.opened if "passwd" in p or "decoy" in p or ".ssh" in p]
    assert touched == [], f"the upload's name was opened as a path: {touched}"
    assert tree_snapshot(tmp_path) == before


def test_oversized_upload_is_refused_before_decoding(monkeypatch):
    big = png((8, 8)) + b"\0" * 20_000_001
    with mock.patch.object(Image, "open", side_effect=AssertionError("decoded despite the byte cap")):
        with pytest.raises(InputError, match=r"upload.png: 20,000,\d+ bytes, more than the 20 MB accepted"):
            read_image_upload(big, "upload.png")
        with pytest.raises(InputError, match="more than the 20 MB accepted"):
            read_cloud_upload(big, "upload.ply", ("upload", 1, "upload.ply"))


class _Wire:
    """A viser server with one upload button and the explorer's guard; messages go through viser's dispatch."""

    def __init__(self, max_bytes: int) -> None:
        import viser

        from explorer.upload_guard import UploadGuard

        self.server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        self.button = self.server.gui.add_upload_button("upload")
        self.refusals: list[tuple[int, str, str]] = []
        self.guard = UploadGuard(self.server, max_bytes, lambda *refusal: self.refusals.append(refusal))
        self._count = 0

    def send(self, client: int, message) -> None:
        """Dispatch as a message from ``client``, on the server's own event loop (as the websocket does)."""
        handling = self.server._websock_server._handle_incoming_message(client, message)
        asyncio.run_coroutine_threadsafe(handling, self.server.gui._event_loop).result(timeout=10)

    def start(self, client: int, size: int, parts: int, name: str = "scan.ply") -> str:
        from viser import _messages

        self._count += 1
        transfer = f"transfer-{self._count}"
        self.send(client, _messages.FileTransferStartUpload(
            source_component_uuid=self.button._impl.uuid, transfer_uuid=transfer, filename=name,
            mime_type="application/octet-stream", part_count=parts, size_bytes=size))
        return transfer

    def part(self, client: int, transfer: str, index: int, content: bytes) -> None:
        from viser import _messages

        self.send(client, _messages.FileTransferPart(
            source_component_uuid=self.button._impl.uuid, transfer_uuid=transfer, part_index=index, content=content))

    def buffered(self) -> int:
        return sum(len(c) for state in self.server.gui._current_file_upload_states.values() for c in state["parts"].values())


@pytest.fixture
def wire():
    w = _Wire(max_bytes=1_000)
    try:
        yield w
    finally:
        w.server.stop()


def test_upload_guard_passes_an_upload_within_the_cap(wire):
    transfer = wire.start(1, size=10, parts=2, name="ok.ply")
    wire.part(1, transfer, 0, b"01234")
    assert wire.buffered() == 5 and wire.guard.in_flight(1) == 1
    wire.part(1, transfer, 1, b"56789")
    assert wire.button.value.name == "ok.ply" and wire.button.value.content == b"0123456789"
    assert wire.refusals == [] and wire.guard.in_flight() == 0


def test_upload_guard_refuses_a_declared_oversize_before_buffering(wire):
    transfer = wire.start(1, size=1_001, parts=2, name="big.ply")
    assert wire.guard.in_flight() == 0
    assert wire.refusals == [(1, "big.ply", "1,001 bytes, more than the 1,000 bytes accepted")]
    for index in range(2):  # the browser goes on sending: every part is ignored, nothing kept
        wire.part(1, transfer, index, b"x" * 600)
    assert wire.buffered() == 0 and wire.button.value.content == b""


def test_upload_guard_drops_a_transfer_that_sends_more_than_it_declared(wire):
    transfer = wire.start(1, size=10, parts=2, name="liar.ply")
    wire.part(1, transfer, 0, b"0123")
    wire.part(1, transfer, 1, b"y" * 900)  # 904 bytes for a declared 10
    assert wire.buffered() == 0 and wire.guard.in_flight() == 0
    assert wire.refusals == [(1, "liar.ply", "the upload sent more bytes than it declared")]
    assert wire.button.value.content == b""


def test_upload_guard_limits_transfers_in_flight_per_client(wire):
    from explorer.upload_guard import MAX_TRANSFERS_PER_CLIENT

    first = [wire.start(1, size=10, parts=1) for _ in range(MAX_TRANSFERS_PER_CLIENT)]
    wire.start(1, size=10, parts=1, name="one.too.many")
    assert wire.guard.in_flight(1) == MAX_TRANSFERS_PER_CLIENT
    assert wire.refusals[-1][1] == "one.too.many" and "at most" in wire.refusals[-1][2]
    wire.start(2, size=10, parts=1)  # another client is not held back
    assert wire.guard.in_flight(2) == 1
    wire.part(2, first[0], 0, b"0123456789")  # nor can it feed client 1's transfer
    assert wire.guard.in_flight(1) == MAX_TRANSFERS_PER_CLIENT and wire.buffered() == 0
    wire.part(1, first[0], 0, b"0123456789")
    assert wire.guard.in_flight(1) == MAX_TRANSFERS_PER_CLIENT - 1
    # Nonsense counts are refused too.
    wire.start(3, size=5, parts=50, name="odd")
    wire.start(3, size=-1, parts=0, name="odder")
    assert [r[1] for r in wire.refusals[-2:]] == ["odd", "odder"] and wire.guard.in_flight(3) == 0


def png_bomb(width: int, height: int) -> bytes:
    """A complete, valid PNG of ``width x height`` black grey pixels, compressed to a few kilobytes."""
    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)

    packer = zlib.compressobj(9)
    row = b"\0" * (1 + width)  # filter byte, then the row
    data = b"".join(packer.compress(row) for _ in range(height)) + packer.flush()
    header = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", data) + chunk(b"IEND", b"")


def test_decompression_bomb_is_refused_from_its_header():
    bomb = png_bomb(10_000, 10_000)  # 100 megapixels, 100 MB decoded
    assert len(bomb) < 200_000
    started = time.perf_counter()
    with mock.patch.object(ImageFile.ImageFile, "load", side_effect=AssertionError("the bomb was decoded")):
        with pytest.raises(FileFormatError, match=r"bomb.png: .*pixels"):
            read_image_upload(bomb, "bomb.png")
        with pytest.raises(FileFormatError, match="pixels"):
            iag_io.load_image((bomb, "bomb.png"), max_pixels=20_000_000)
    assert time.perf_counter() - started < 2.0
    # Within the cap, the same construction decodes to exactly the pixels it holds.
    small = iag_io.load_image((png_bomb(300, 200), "small.png"))
    assert small.size == (300, 200) and not np.asarray(small).any()


def npz_of_zeros(points: int) -> bytes:
    """An .npz whose 'points' array is ``[points, 3]`` float32 zeros, written in chunks (never whole in memory)."""
    buffer = io.BytesIO()
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f4", "fortran_order": False, "shape": (points, 3)})
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        with archive.open("points.npy", "w", force_zip64=True) as member:
            member.write(header.getvalue())
            chunk = bytes(12 * 100_000)
            for start in range(0, points, 100_000):
                member.write(chunk[: 12 * min(100_000, points - start)])
    return buffer.getvalue()


def test_compressed_array_bomb_is_refused_before_unpacking():
    bomb = npz_of_zeros(20_000_000)  # 240 MB of zeros
    assert len(bomb) < 1_000_000
    tracemalloc.start()
    try:
        with pytest.raises(FileFormatError, match=r"scan.npz: array 'points' would unpack to 240,000,000 bytes, more than the 20,000,000"):
            read_cloud_upload(bomb, "scan.npz", ("upload", 1, "scan.npz"))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 30_000_000, f"{peak:,} bytes allocated while refusing"
    # Under the caps the same construction reads back.
    np.testing.assert_array_equal(read_cloud((npz_of_zeros(1000), "ok.npz")), np.zeros((1000, 3), np.float32))


MESH = trimesh.creation.icosphere(subdivisions=2)  # 162 vertices, 320 faces


@pytest.mark.parametrize("suffix", [".ply", ".obj", ".off", ".stl", ".glb"])
def test_meshes_over_the_element_cap_are_refused_before_loading(suffix, monkeypatch):
    data = MESH.export(file_type=suffix[1:])
    data = data.encode() if isinstance(data, str) else data
    monkeypatch.setattr(clouds_io, "MAX_MESH_ELEMENTS", 100)
    with mock.patch.object(trimesh, "load", side_effect=AssertionError("loaded despite the cap")):
        with pytest.raises(FileFormatError, match=rf"sphere{suffix}: has \d+ vertices and \d+ faces, more than the 100 accepted"):
            read_cloud((data, f"sphere{suffix}"))
    monkeypatch.setattr(clouds_io, "MAX_MESH_ELEMENTS", 5_000_000)
    assert read_cloud((data, f"sphere{suffix}")).shape == (2048, 3)  # the same file, under the cap


@pytest.mark.parametrize(
    "suffix, header",
    [
        (".ply", "ply\nformat binary_little_endian 1.0\nelement vertex 3000000000\nproperty float x\nproperty float y\n"
                 "property float z\nend_header\n"),
        (".ply", "ply\nformat ascii 1.0\n" + "comment padding\n" * 10_000 + "element vertex 900000000\nproperty float x\n"
                 "property float y\nproperty float z\nend_header\n0 0 0\n"),
        (".off", "OFF\n" + "# padding\n" * 50 + "800000000 1600000000 0\n0 0 0\n"),
    ],
)
def test_mesh_headers_claiming_huge_counts_are_refused(suffix, header):
    with mock.patch.object(trimesh, "load", side_effect=AssertionError("loaded despite the header")):
        with pytest.raises(FileFormatError, match="more than the 5,000,000 accepted"):
            read_cloud_upload(header.encode(), f"claims{suffix}", ("upload", 1, "claims"))


# ------------------------------------------------------------------ what is written


def test_explorer_writes_nothing(context, file_activity, tmp_path, monkeypatch):
    """Uploads, grounding, model and box changes: no file is created, changed or removed."""
    monkeypatch.chdir(tmp_path)
    session = FakeSession(context)
    gui = FakeGui()
    build_uploads_panel(gui, session)
    image_button, cloud_button = gui.buttons
    buffer = io.BytesIO()
    np.save(buffer, np.random.default_rng(1).normal(size=(300, 3)))
    with file_activity.watch() as seen:
        image_button.upload(png((64, 48)), "photo.png")
        cloud_button.upload(buffer.getvalue(), "scan.npy")
        cloud_button.upload(b"ply\nnot really\n", "broken.ply")  # refused: a notification, nothing else
        state = session.state
        state.ground()
        state.set_box("object", (5.0, 5.0, 40.0, 30.0))
        state.set_model("small")
        state.ground()
    assert state.is_current and state.cloud.name == "scan.npy"
    assert [n[0] for n in session.notes if n[2]] == ["Point cloud not loaded"]
    assert seen.written == []
    assert list(tmp_path.iterdir()) == []


def test_exports_are_downloads_and_write_nothing(context, file_activity, tmp_path, monkeypatch):
    """The explorer's exports (figure, PLY, NPZ) of uploads with hostile names: bytes for the browser, no file on the server."""
    from explorer.panels.export import export_name, figure_png, main_view, npz_bytes, paper_figure, ply_bytes

    monkeypatch.chdir(tmp_path)
    session = FakeSession(context)
    gui = FakeGui()
    build_uploads_panel(gui, session)
    image_button, cloud_button = gui.buttons
    points = np.random.default_rng(4).normal(size=(200, 3)).astype(np.float32)
    image_button.upload(png((64, 48)), "../../etc/passwd\nend_header.png")
    cloud_button.upload(cloud_bytes(points), "..\\..\\x\ncomment injected.ply")
    state = session.state
    state.ground()
    figure_png(paper_figure(main_view(state), panel_size=60))  # matplotlib's first use may fill its font cache
    with file_activity.watch() as seen:
        study = main_view(state)
        png_data = figure_png(paper_figure(study, panel_size=80))
        ply = ply_bytes(study, np.zeros((1, 3)), [np.full((200, 3), 128, np.uint8)])
        npz = npz_bytes(study, np.zeros((1, 3)))
        names = [export_name(study.kind, suffix) for suffix in (".png", ".ply", ".npz")]
    assert seen.written == [] and list(tmp_path.iterdir()) == []
    assert png_data.startswith(b"\x89PNG") and npz.startswith(b"PK")
    header = ply[: ply.index(b"end_header\n")].decode("ascii", "replace").splitlines()
    # The upload's name cannot add a line to the PLY header (its control characters are gone).
    assert all(line.split(" ", 1)[0] in ("ply", "format", "comment", "element", "property") for line in header), header
    assert sum(line.startswith("element") for line in header) == 1
    assert all(name.startswith("iag_pair_") and "/" not in name and "passwd" not in name for name in names)


def test_command_lines_write_only_their_outputs(checkpoint, tmp_path, file_activity, monkeypatch, capsys):
    from iag.cli.eval import main as eval_main
    from iag.cli.infer import main as infer_main

    inputs, export, cwd = tmp_path / "inputs", tmp_path / "export", tmp_path / "cwd"
    for folder in (inputs, export, cwd):
        folder.mkdir()
    monkeypatch.chdir(cwd)
    (inputs / "photo.png").write_bytes(png((80, 60)))
    np.save(inputs / "cloud.npy", np.random.default_rng(2).normal(size=(500, 3)))
    data = make_tiny_piad(inputs / "piad", images_per_class=1, clouds_per_class=1)
    before = tree_snapshot(inputs)

    with file_activity.watch() as seen:
        assert infer_main(["--checkpoint", str(checkpoint), "--image", str(inputs / "photo.png"), "--boxes", "5,5,70,50",
                           "--points", str(inputs / "cloud.npy"), "--out", str(export / "heat.npz"), "--out", str(export / "heat.ply")]) == 0
        assert eval_main(["--data", str(data), "--setting", "Seen", "--checkpoint", str(checkpoint),
                          "--out", str(export / "results.json"), "--save-predictions", "--no-progress", "--device", "cpu"]) == 0
    capsys.readouterr()
    outside = [(event, path) for event, path in seen.written if not Path(os.path.abspath(path)).is_relative_to(export)]
    assert outside == [], f"written outside the export folder: {outside}"
    assert sorted(p.name for p in export.iterdir()) == sorted(
        ["heat.npz", "heat.ply", "results.json", "results_overall.csv", "results_per_affordance.csv",
         "results_per_object.csv", "results_per_sample.csv", "results_predictions.npz"]
    )  # and no temporary file left behind
    assert tree_snapshot(inputs) == before and list(cwd.iterdir()) == []


# ------------------------------------------------------------------ checkpoints carrying code


class CreatesMarker:
    """Unpickles as a call creating ``marker``: what a malicious checkpoint does."""

    def __init__(self, marker: Path, how: str):
        self.marker, self.how = str(marker), how

    def __reduce__(self):
        if self.how == "system":
            return (os.system, (f"touch {self.marker}",))
        if self.how == "open":
            return (open, (self.marker, "w"))
        return (os.makedirs, (self.marker,))


@pytest.fixture(scope="module")
def malicious(tmp_path_factory, checkpoint):
    """Checkpoints in the published layout with one pickled call hidden inside; and the marker they would create."""
    folder = tmp_path_factory.mktemp("malicious")
    marker = folder / "code_ran"
    state = torch.load(checkpoint, weights_only=True)
    files = {}
    for how in ("system", "open", "makedirs"):
        evil = CreatesMarker(marker, how)
        for where, payload in {
            "top": evil,
            "beside": {**state, "Epoch": evil},
            "in the weights": {**state, "model": {**state["model"], "extra": evil}},
        }.items():
            for legacy in (False, True):
                path = folder / f"{how}_{where.replace(' ', '_')}_{'legacy' if legacy else 'zip'}.pt"
                torch.save(payload, path, _use_new_zipfile_serialization=not legacy)
                files[path.name] = path
    return files, marker


def test_a_checkpoint_carrying_code_is_refused_and_never_runs(malicious):
    files, marker = malicious
    for path in files.values():
        for load in (read_checkpoint, iag.load_model):
            with pytest.raises(CheckpointError) as info:
                load(path)
            message = str(info.value)
            assert message.startswith(str(path)) and "refused" in message and "pickled Python objects" in message, message
        assert not marker.exists(), f"{path.name}: the pickled code ran"


def test_every_command_line_refuses_such_a_checkpoint(malicious, tmp_path, capsys, monkeypatch):
    from explorer.launch import main as explore_main
    from iag.cli.eval import main as eval_main
    from iag.cli.infer import main as infer_main
    from iag.cli.train import main as train_main

    files, marker = malicious
    evil = files["system_in_the_weights_zip.pt"]
    (tmp_path / "photo.png").write_bytes(png((40, 30)))
    np.save(tmp_path / "cloud.npy", np.random.default_rng(3).normal(size=(100, 3)))
    data = make_tiny_piad(tmp_path / "piad", images_per_class=2, clouds_per_class=1)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    shutil.copyfile(evil, run_dir / "last.pt")  # a planted "checkpoint" to resume from
    config = iag.train.TrainConfig(data=str(data), out=str(run_dir), epochs=2, batch_size=2, num_workers=0, **SMALL)
    (run_dir / "train_config.json").write_text(json.dumps(config.to_dict()))
    monkeypatch.setattr("explorer.app.create_app", mock.Mock(side_effect=AssertionError("served with a refused model")))
    commands = {
        "iag-infer": lambda: infer_main(["--checkpoint", str(evil), "--image", str(tmp_path / "photo.png"), "--boxes", "1,1,30,20",
                                         "--points", str(tmp_path / "cloud.npy"), "--out", str(tmp_path / "o.npz")]),
        "iag-eval": lambda: eval_main(["--data", str(data), "--setting", "Seen", "--checkpoint", str(evil),
                                       "--out", str(tmp_path / "r.json"), "--no-progress", "--device", "cpu"]),
        "iag-train --resume": lambda: train_main(["--out", str(run_dir), "--resume", "--no-progress", "-q"]),
        "iag-train --image-weights": lambda: train_main(["--data", str(data), "--out", str(tmp_path / "r2"), "--image-weights", str(evil),
                                                         "--epochs", "1", "--batch-size", "2", "--no-progress", "-q", *SMALL_FLAGS]),
    }
    for name, command in commands.items():
        assert command() == 2, name
        err = capsys.readouterr().err
        named = "last.pt" if "resume" in name else evil.name
        assert err.startswith("error: ") and named in err and "Traceback" not in err, (name, err)
        assert not marker.exists(), f"{name}: the pickled code ran"
    # The explorer serves its loading page first, then refuses the model with the same message, never serving it.
    monkeypatch.setattr("explorer.app.ExplorerApp", mock.Mock(side_effect=AssertionError("served with a refused model")))
    (tmp_path / "data").mkdir()
    assert explore_main(["--data", str(tmp_path / "data"), "--checkpoint", str(evil), "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert "refused" in err and "Traceback" not in err and not marker.exists()


def test_arrays_carrying_code_are_refused(tmp_path):
    marker = tmp_path / "array_code_ran"
    for suffix in (".npy", ".npz"):
        buffer = io.BytesIO()
        payload = np.array([CreatesMarker(marker, "system"), 1.0], dtype=object)
        (np.save if suffix == ".npy" else lambda b, a: np.savez(b, points=a))(buffer, payload)
        with pytest.raises(FileFormatError, match=rf"evil{suffix}: is not a readable"):
            read_cloud_upload(buffer.getvalue(), f"evil{suffix}", ("upload", 1, "evil"))
    assert not marker.exists()


def _calls(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            yield node, ast.unparse(node.func)


def test_every_load_in_the_code_is_safe():
    """torch.load always with weights_only=True, np.load with allow_pickle=False; no pickle, eval or exec at all."""
    sources = [p for folder in ("iag", "explorer", "benchmarks", "scripts") for p in sorted((REPO / folder).rglob("*.py"))]
    assert len(sources) > 20
    torch_loads = 0
    for path in sources:
        tree = ast.parse(path.read_text(), filename=str(path))
        for call, name in _calls(tree):
            keywords = {k.arg: k.value for k in call.keywords}
            where = f"{path.relative_to(REPO)}:{call.lineno}"
            if name == "torch.load":
                torch_loads += 1
                value = keywords.get("weights_only")
                assert isinstance(value, ast.Constant) and value.value is True, f"{where}: torch.load without weights_only=True"
            elif name in ("np.load", "numpy.load"):
                value = keywords.get("allow_pickle")
                assert isinstance(value, ast.Constant) and value.value is False, f"{where}: np.load without allow_pickle=False"
            assert name not in ("pickle.load", "pickle.loads", "eval", "exec", "marshal.loads", "yaml.load", "dill.load"), where
    assert torch_loads >= 1  # the one reader, iag.network.checkpoint._load_file (checkpoints and trunk weights alike)


def test_torch_load_is_called_weights_only(checkpoint, monkeypatch, tmp_path):
    calls = []
    real = torch.load

    def spy(*args, **kwargs):
        calls.append(kwargs.get("weights_only"))
        return real(*args, **kwargs)

    monkeypatch.setattr(torch, "load", spy)
    iag.load_model(checkpoint)
    from explorer.app import open_context

    open_context(None, "Seen", [checkpoint], "cpu", warm_up=False)
    torchvision_file = tmp_path / "trunk.pth"
    torch.save(IAG(SMALL_CONFIG).img_encoder.model.state_dict(), torchvision_file)
    iag.train.load_image_weights(IAG(SMALL_CONFIG), str(torchvision_file))
    assert calls == [True, True, True]


# ------------------------------------------------------------------ network


def test_loopback_is_the_default():
    from explorer import app as app_module
    from explorer import launch, server

    assert launch.build_parser().parse_args([]).host == "127.0.0.1"
    for function in (launch.serve, app_module.create_app, app_module.ExplorerApp.__init__, server.open_server):
        assert inspect.signature(function).parameters["host"].default == "127.0.0.1", function.__qualname__


@pytest.mark.parametrize(
    "host, warned",
    [("0.0.0.0", True), ("::", True), ("192.168.1.20", True), ("example.org", True),
     ("127.0.0.1", False), ("localhost", False), ("::1", False), ("127.0.0.2", False)],
)
def test_a_warning_when_listening_beyond_loopback(host, warned, checkpoint, tmp_path, monkeypatch, capsys):
    from explorer import launch

    hosts = []

    def stop_here(host, port):
        hosts.append(host)
        raise InputError("stopped before serving (test)")

    monkeypatch.setattr("explorer.launch.open_server", stop_here)
    monkeypatch.setattr(torch, "set_num_threads", lambda n: None)  # serve() would change this process's threads
    assert launch.main(["--host", host, "--data", str(tmp_path), "--checkpoint", str(checkpoint)]) == 2
    err = capsys.readouterr().err
    assert hosts == [host]  # the address asked for is the one bound
    assert ("warning: listening on" in err and "not on loopback" in err) == warned, err


def listening_addresses(port: int) -> list[str]:
    """Local addresses of the sockets listening on ``port`` (from /proc/net/tcp and tcp6)."""
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with contextlib.suppress(OSError):
            for line in Path(table).read_text().splitlines()[1:]:
                fields = line.split()
                address, hex_port = fields[1].rsplit(":", 1)
                if int(hex_port, 16) == port and fields[3] == "0A":  # 0A: LISTEN
                    found.append(address)
    return found


@pytest.fixture(scope="module")
def served(context):
    from explorer.app import ExplorerApp

    app = ExplorerApp(context, port=0)  # the default host
    try:
        yield app
    finally:
        app.stop()


@pytest.mark.skipif(not Path("/proc/net/tcp").is_file(), reason="needs Linux's /proc/net/tcp")
def test_the_server_listens_on_loopback_only(served):
    addresses = listening_addresses(served.port)
    assert addresses == ["0100007F"], addresses  # 127.0.0.1, little-endian hex; not 0.0.0.0 or ::
    assert served.url == f"http://127.0.0.1:{served.port}"


def http_get(port: int, path: str) -> tuple[int, bytes]:
    """Status and body of a raw GET of ``path`` exactly as given (no client-side normalisation)."""
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        sock.sendall(f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n".encode("latin-1"))
        chunks = []
        while chunk := sock.recv(65536):
            chunks.append(chunk)
    response = b"".join(chunks)
    head, _, body = response.partition(b"\r\n\r\n")
    return int(head.split()[1]), body


TRAVERSALS = [
    "/../../etc/passwd",
    "/../../../../../../../../etc/passwd",
    "/%2e%2e/%2e%2e/%2e%2e/etc/passwd",
    "/%2e%2e%2f%2e%2e%2f%2e%2e%2fetc%2fpasswd",
    "/..%2f..%2f..%2f..%2fetc%2fpasswd",
    "/%252e%252e/%252e%252e/etc/passwd",
    "/assets/../../../../../../etc/passwd",
    "/assets/%2e%2e/%2e%2e/%2e%2e/%2e%2e/%2e%2e/etc/passwd",
    "/..\\..\\..\\..\\etc\\passwd",
    "/%5c..%5c..%5c..%5cetc%5cpasswd",
    "//etc/passwd",
    "/etc/passwd",
    "/proc/self/environ",
    "/%2fproc%2fself%2fenviron",
    "/../../iag/io/__init__.py",
    "/%2e%2e/%2e%2e/%2e%2e/%2e%2e/%2e%2e/pyproject.toml",
    "/../_viser.py",
    "/.%2e/.%2e/.%2e/.%2e/etc/passwd",
    "/index.html/../../../etc/passwd",
    "/?/../../etc/passwd",
]


def test_the_http_server_returns_only_its_own_static_files(served):
    import viser

    build = Path(viser.__file__).resolve().parent / "client" / "build"
    own = {hashlib.sha256(p.read_bytes()).hexdigest() for p in build.rglob("*") if p.is_file()}
    status, index = http_get(served.port, "/")
    assert status == 200 and hashlib.sha256(index).hexdigest() in own and b"<html" in index.lower()  # the probe is real
    secrets = [Path("/etc/passwd").read_bytes()[:64]] if Path("/etc/passwd").is_file() else []
    secrets += [(REPO / "iag" / "data" / "io" / "__init__.py").read_bytes()[:64], (REPO / "pyproject.toml").read_bytes()[:64]]
    for path in TRAVERSALS:
        status, body = http_get(served.port, path)
        if status == 200:
            assert hashlib.sha256(body).hexdigest() in own, f"{path}: 200 with a body that is not one of the app's files"
        else:
            assert status in (400, 404), (path, status)
        assert not any(secret in body for secret in secrets), f"{path}: served a file from outside the app"


# ------------------------------------------------------------------ training faults


def small_run(data: Path, out: Path, *extra: str) -> list[str]:
    return ["--data", str(data), "--out", str(out), "--epochs", "2", "--batch-size", "2", "--val-fraction", "0.34",
            "--num-workers", "0", "--no-progress", "-q", *SMALL_FLAGS, *extra]


@contextlib.contextmanager
def tmpfs(folder: Path, size: str, *options: str):
    """A small tmpfs at ``folder`` (root only); skips the test where it cannot be mounted."""
    folder.mkdir(parents=True, exist_ok=True)
    command = ["mount", "-t", "tmpfs", "-o", ",".join([f"size={size}", *options]), "tmpfs", str(folder)]
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        pytest.skip(f"cannot mount a tmpfs here ({exc})")
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], capture_output=True, timeout=30)


@pytest.fixture(scope="module")
def tiny_piad(tmp_path_factory) -> Path:
    return make_tiny_piad(tmp_path_factory.mktemp("train") / "Data")


def fill_disk_after_first_checkpoint(monkeypatch, folder: Path, leave: int, simulate: bool) -> list[str]:
    """After the first checkpoint, the disk under ``folder`` fills up, leaving ``leave`` bytes free.

    With ``simulate`` (where no small file system can be mounted), every later
    checkpoint write under ``folder`` stops part-way with ENOSPC instead.
    """
    saved: list[str] = []
    real_save, real_torch_save = iag.train.loop.save_checkpoint, torch.save

    def torch_save_on_a_full_disk(obj, f, *args, **kwargs):
        if str(getattr(f, "name", f)).startswith(str(folder)):
            f.write(b"\0" * 4096)  # what fitted
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_torch_save(obj, f, *args, **kwargs)

    def save_then_fill(path, *args, **kwargs):
        real_save(path, *args, **kwargs)
        saved.append(Path(path).name)
        if len(saved) > 1:
            return
        if simulate:
            monkeypatch.setattr(torch, "save", torch_save_on_a_full_disk)
            return
        with open(folder / "ballast", "wb") as ballast:
            remaining = shutil.disk_usage(folder).free - leave
            with contextlib.suppress(OSError):  # the last block may not fit
                while remaining > 0:
                    remaining -= ballast.write(b"\0" * min(remaining, 1 << 20))

    monkeypatch.setattr(iag.train.loop, "save_checkpoint", save_then_fill)
    return saved


class FullDiskLog(io.StringIO):
    """The run's log file on a disk that fills up: writes fail with ENOSPC once ``full[0]`` is set."""

    def __init__(self, path: Path, full: list[bool]):
        super().__init__()
        self.real = open(path, "a", encoding="utf-8")  # noqa: SIM115 - closed with this object
        self.full = full

    def write(self, text: str) -> int:
        if self.full[0]:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self.real.write(text)

    def flush(self) -> None:
        self.real.flush()

    def close(self) -> None:
        self.real.close()
        super().close()


@pytest.mark.slow
@pytest.mark.parametrize("disk", ["tmpfs, nothing left", "tmpfs, 100 kB left", "simulated", "simulated, log write fails"])
def test_a_full_disk_keeps_the_last_checkpoint_and_the_run_resumes(disk, tiny_piad, tmp_path, monkeypatch, capsys):
    from iag.cli.train import main as train_main

    folder = tmp_path / "disk"
    with contextlib.ExitStack() as stack:
        if disk.startswith("tmpfs"):
            stack.enter_context(tmpfs(folder, "96m"))
        else:
            folder.mkdir()
        run_dir = folder / "run"
        with monkeypatch.context() as patch:
            saved = fill_disk_after_first_checkpoint(patch, folder, 0 if "nothing" in disk else 100_000, disk.startswith("simulated"))
            if disk == "simulated, log write fails":  # the next log line, before the next checkpoint, finds the disk full
                full = [False]
                real_save = iag.train.loop.save_checkpoint
                patch.setattr(iag.train.loop, "save_checkpoint", lambda *a, **k: (real_save(*a, **k), full.__setitem__(0, True)))
                patch.setattr(iag.train.run_files, "open", lambda path, *a, **k: FullDiskLog(path, full), raising=False)
            status = train_main(small_run(tiny_piad, run_dir, "--save-every", "1"))
            err = capsys.readouterr().err
        assert saved == ["last.pt"]  # one checkpoint written, then the disk was full
        assert status == 2, err
        assert err.startswith("error: ") and "No space left on device" in err and "Traceback" not in err, err
        # The previous checkpoint is whole and no partial file is left.
        checkpoint = read_checkpoint(run_dir / "last.pt")
        assert checkpoint["step"] == 1
        assert not list(run_dir.glob(".*.tmp"))
        # Space again: the run resumes from step 1 and ends as an uninterrupted run would.
        (folder / "ballast").unlink(missing_ok=True)
        assert train_main(["--out", str(run_dir), "--resume", "--no-progress", "-q"]) == 0
        capsys.readouterr()
        final = read_checkpoint(run_dir / "last.pt")
        assert (final["step"], final["Epoch"]) == (4, 2)
        steps = [json.loads(line)["step"] for line in (run_dir / "log.jsonl").read_text().splitlines()
                 if json.loads(line)["kind"] == "step"]
        assert steps == [1, 2, 3, 4]


@pytest.mark.parametrize("how", ["read-only file system", "permissions", "a file in the way"])
def test_an_unwritable_run_folder_is_refused_before_any_work(how, tiny_piad, tmp_path, monkeypatch, capsys):
    from iag.cli.eval import main as eval_main
    from iag.cli.train import main as train_main

    with contextlib.ExitStack() as stack:
        if how == "read-only file system":
            out = stack.enter_context(tmpfs(tmp_path / "ro", "1m", "ro")) / "run"
        elif how == "permissions":
            if os.geteuid() == 0:
                pytest.skip("root writes through file permissions")
            locked = tmp_path / "locked"
            locked.mkdir()
            locked.chmod(0o500)
            stack.callback(locked.chmod, 0o700)
            out = locked / "run"
        else:
            (tmp_path / "blocker").write_text("a file, not a folder")
            out = tmp_path / "blocker" / "run"
        no_work = mock.Mock(side_effect=AssertionError("work started before the output was checked"))
        monkeypatch.setattr(iag.train.loop, "PiadDataset", no_work)
        monkeypatch.setattr("iag.evaluation.eval_command.PiadDataset", no_work)
        started = time.perf_counter()
        assert train_main(small_run(tiny_piad, out)) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and f"{out}: cannot write output here" in err and "Traceback" not in err, err
        ckpt = build_small_checkpoint(tmp_path / "model.pt")
        assert eval_main(["--data", str(tiny_piad), "--setting", "Seen", "--checkpoint", str(ckpt), "--out", str(out / "r.json"),
                          "--no-progress", "--device", "cpu"]) == 2
        err = capsys.readouterr().err
        assert "cannot write output here" in err and "Traceback" not in err, err
        assert time.perf_counter() - started < 30
        no_work.assert_not_called()
