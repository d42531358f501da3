"""Fuzzing of every parser a user can feed, with hypothesis.

Parsers: PIAD point files, LabelMe JSON, split lists (PiadDataset and the
explorer's catalog), images (uploads and files), clouds in every format, box
strings and checkpoint files. The property is the same for each:

- a bad input ends in one of the project's exception types
  (:class:`iag.errors.IagError`) whose message names the input, never in
  another exception;
- a valid input round-trips (the values read are the values written), so
  nothing is silently wrong;
- no input hangs: every example runs under a hard per-example deadline
  (SIGALRM, :data:`EXAMPLE_SECONDS`), whose expiry fails the test.

The number of examples per parser is fixed (derandomised, so CI always tries
the same inputs); ``IAG_FUZZ_EXAMPLES=N`` raises every parser to at least N
random examples for a deeper run. The examples really tried are counted and
printed at the end of the module ("fuzzed inputs: ..."); with
``IAG_FUZZ_REPORT=PATH`` they are also written there as JSON.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import signal
import string
import struct
import time
import zlib
from collections import Counter
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
import torch
import trimesh
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from PIL import Image, ImageFile

import iag
import iag.data.io as iag_io
import iag.data.io.boxes as boxes_io
import iag.data.io.piad_points as piad_points_io
from iag.network.checkpoint import read_checkpoint
from iag.constants import AFFORDANCES, OBJECTS
from iag.data.piad_dataset import PiadDataset
from iag.errors import DatasetError, FileFormatError, IagError, InputError
from iag.data.io import (
    BoxPair,
    check_box,
    check_boxes,
    load_image,
    parse_box_string,
    read_cloud,
    read_cloud_with_labels,
    read_labelme_boxes,
    read_piad_points,
)
from iag.network.model import IAG, IAGConfig

from explorer.catalog import DatasetCatalog
from explorer.uploads import read_cloud_upload, read_image_upload

# PIL and torch warn about what they skip in a damaged file; the tests check what comes out.
pytestmark = [pytest.mark.filterwarnings("ignore::UserWarning:PIL"), pytest.mark.filterwarnings("ignore::UserWarning:torch"), pytest.mark.slow]

DEEP = int(os.environ.get("IAG_FUZZ_EXAMPLES", "0") or 0)
# Hard limit on one example; generous so that a loaded CI machine does not trip it.
EXAMPLE_SECONDS = 20.0
TINY = IAGConfig(image_backbone="mobilenet_v3_small", dim=32, point_width=0.125, group_scale=0.25)

TRIED: Counter = Counter()  # examples run, per parser (this test module's own tally)
SLOWEST: dict[str, float] = {}


def fuzz(examples: int):
    """Hypothesis settings of one parser's fuzz test: ``examples`` (or IAG_FUZZ_EXAMPLES) inputs."""
    return settings(
        max_examples=max(examples, DEEP),
        deadline=None,  # the hard per-example deadline of `attempt` replaces hypothesis' soft one
        database=None,  # nothing written into the working tree
        derandomize=not DEEP,
        suppress_health_check=list(HealthCheck),
        print_blob=True,
    )


class Hang(BaseException):
    """An example ran past its deadline (a BaseException, so no ``except Exception`` in a parser hides it)."""


@contextlib.contextmanager
def attempt(parser: str, seconds: float = EXAMPLE_SECONDS):
    """Count one example of ``parser`` and fail it as a hang after ``seconds``."""
    TRIED[parser] += 1

    def expire(signum, frame):
        raise Hang(f"{parser}: no answer within {seconds} s")

    started = time.monotonic()
    previous = signal.signal(signal.SIGALRM, expire)
    outer, _ = signal.setitimer(signal.ITIMER_REAL, seconds)  # pytest-timeout's alarm, if any, is restored below
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
        elapsed = time.monotonic() - started
        SLOWEST[parser] = max(SLOWEST.get(parser, 0.0), elapsed)
        if outer:
            signal.setitimer(signal.ITIMER_REAL, max(outer - elapsed, 1e-3))


def refused_or(call, name: str):
    """``call()``'s result, or None when it raised an IagError naming ``name``; any other exception fails."""
    try:
        return call()
    except IagError as exc:
        assert name in str(exc), f"the message does not name {name!r}: {exc}"
        return None


def refused(call, name: str, *words: str) -> IagError:
    """The IagError ``call()`` must raise, naming ``name`` and saying each of ``words``."""
    try:
        result = call()
    except IagError as exc:
        message = str(exc)
        assert name in message, f"the message does not name {name!r}: {message}"
        for word in words:
            assert word in message, f"{word!r} not in {message!r}"
        return exc
    raise AssertionError(f"{name}: accepted, expected a refusal ({words}); got {type(result).__name__}")


@pytest.fixture(scope="module", autouse=True)
def fuzz_summary(request):
    """Print (and with IAG_FUZZ_REPORT, save) how many inputs each parser was fed."""
    yield
    if not TRIED:
        return
    total = sum(TRIED.values())
    parts = ", ".join(f"{name} {count}" for name, count in sorted(TRIED.items()))
    slowest = max(SLOWEST.values()) if SLOWEST else 0.0
    line = f"fuzzed inputs: {total} ({parts}); slowest example {slowest:.2f} s"
    reporter = request.config.pluginmanager.get_plugin("terminalreporter")
    capture = request.config.pluginmanager.get_plugin("capturemanager")
    if reporter is not None:
        with capture.global_and_fixture_disabled() if capture is not None else contextlib.nullcontext():
            reporter.write_line("")
            reporter.write_line(line)
    report = os.environ.get("IAG_FUZZ_REPORT")
    if report:
        Path(report).write_text(
            json.dumps({"total": total, "per_parser": dict(TRIED), "slowest_s": SLOWEST, "deep": DEEP}, indent=1) + "\n"
        )


def is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


# Tokens without whitespace or any character str.splitlines() breaks on.
TOKEN_ALPHABET = string.ascii_letters + string.digits + "._-+/()[]{}<>!?@#$%^&*=~'\""
junk_tokens = st.text(TOKEN_ALPHABET, min_size=1, max_size=10).filter(lambda s: not is_float(s))
finite32 = st.floats(-1e6, 1e6, width=32, allow_nan=False, allow_infinity=False)
unit32 = st.floats(0.0, 1.0, width=32)


def fmt(value) -> str:
    """A float32 written so that it reads back exactly."""
    return repr(float(value))


# ===================================================================== PIAD point files


@st.composite
def piad_files(draw):
    """A PIAD point file, valid or with one kind of damage: (bytes, kind, line of the damage, words expected)."""
    n = draw(st.integers(1, 30))
    shape_id = draw(junk_tokens)
    cls = draw(st.sampled_from(OBJECTS))
    points = draw(hnp.arrays(np.float32, (n, 3), elements=finite32))
    labels = draw(hnp.arrays(np.float32, (n, len(AFFORDANCES)), elements=unit32))
    rows = [[shape_id, cls, *(fmt(v) for v in points[i]), *(fmt(v) for v in labels[i])] for i in range(n)]
    kind = draw(
        st.sampled_from(
            ["valid", "valid_layout", "tokens", "not_number", "non_finite", "beyond_float32", "label_range", "unknown_class",
             "class_change", "shape_change", "empty", "random_bytes", "non_utf8"]
        )
    )
    row, words = draw(st.integers(0, n - 1)), ()
    if kind == "tokens":
        count = draw(st.integers(1, 40).filter(lambda c: c != 22))  # 0 tokens is a blank line, allowed
        rows[row] = (rows[row] + [fmt(0.5)] * 40)[:count]
        words = (f"got {count}",)
    elif kind == "not_number":
        token = draw(junk_tokens)
        rows[row][draw(st.integers(2, 21))] = token
        words = (f"{token!r} is not a number",)
    elif kind == "non_finite":
        rows[row][draw(st.integers(2, 21))] = draw(st.sampled_from(["nan", "inf", "-inf", "1e999", "NaN", "-Infinity"]))
        words = ("NaN or infinite",)
    elif kind == "beyond_float32":  # finite as float64, infinite once stored as float32
        rows[row][draw(st.integers(2, 4))] = fmt(draw(st.floats(3.5e38, 1e308) | st.floats(-1e308, -3.5e38)))
        words = ("beyond float32 range",)
    elif kind == "label_range":
        column = draw(st.integers(0, len(AFFORDANCES) - 1))
        rows[row][5 + column] = fmt(draw(st.floats(1.01, 1e6) | st.floats(-1e6, -0.01)))
        words = (f"label {AFFORDANCES[column]!r}", "expected a value in [0, 1]")
    elif kind == "unknown_class":
        other = draw(junk_tokens.filter(lambda s: s not in OBJECTS))
        for r in rows:
            r[1] = other
        row, words = 0, (f"unknown object class {other!r}",)
    elif kind in ("class_change", "shape_change"):
        if n == 1:
            kind = "valid"
        else:
            row = draw(st.integers(1, n - 1))
            column = 1 if kind == "class_change" else 0
            other = draw((st.sampled_from(OBJECTS) if column else junk_tokens).filter(lambda s: s != rows[0][column]))
            rows[row][column] = other
            words = (f"{other!r} differs",)
    sep = " "
    newline = "\n"
    blank_before: list[int] = [0] * n
    if kind == "valid_layout":
        sep = draw(st.sampled_from([" ", "\t", "  ", " \t "]))
        newline = draw(st.sampled_from(["\n", "\r\n"]))
        blank_before = draw(st.lists(st.integers(0, 2), min_size=n, max_size=n))
    lines: list[str] = []
    line_of_row: list[int] = []
    for i, tokens in enumerate(rows):
        lines.extend([""] * blank_before[i])
        lines.append(sep.join(tokens))
        line_of_row.append(len(lines))
    text = newline.join(lines) + newline
    data = text.encode("utf-8")
    if kind == "empty":
        data = draw(st.sampled_from(["", "\n", "  \n\t\n", "\r\n\r\n"])).encode()
        words = ("is empty",)
    elif kind == "random_bytes":
        data = draw(st.binary(max_size=600))
    elif kind == "non_utf8":
        at = draw(st.integers(0, len(data)))
        data = data[:at] + draw(st.sampled_from([b"\xff", b"\xc3\x28", b"\x80", b"\xed\xa0\x80"])) + data[at:]
        words = ("not a UTF-8 text file",)
    line = line_of_row[row] if kind not in ("valid", "valid_layout", "empty", "random_bytes", "non_utf8") else None
    return data, kind, line, words, points, labels, cls, shape_id


@fuzz(1000)
@given(piad_files())
@example((b"", "empty", None, ("is empty",), None, None, None, None))
def test_piad_point_files(case):
    data, kind, line, words, points, labels, cls, shape_id = case
    name = "fuzzed_Point_Test.txt"
    with attempt("PIAD point file"):
        if kind in ("valid", "valid_layout"):
            cloud = read_piad_points((data, name))
            np.testing.assert_array_equal(cloud.points, points)
            np.testing.assert_array_equal(cloud.labels, labels)
            assert (cloud.object_class, cloud.shape_id) == (cls, shape_id)
            if len(points) >= 3:
                loaded = read_cloud_with_labels((data, name), max_points=10**6)
                np.testing.assert_array_equal(loaded.points, points)
                np.testing.assert_array_equal(loaded.labels, labels)
            else:  # a cloud to ground needs 3 points
                refused(lambda: read_cloud_with_labels((data, name)), name, "expected at least 3")
        elif kind == "random_bytes":
            cloud = refused_or(lambda: read_piad_points((data, name)), name)
            if cloud is not None:  # only a file that really is one
                assert cloud.points.shape[1:] == (3,) and cloud.labels.shape[1:] == (17,)
                assert np.isfinite(cloud.points).all() and cloud.object_class in OBJECTS
            refused_or(lambda: read_cloud((data, name)), name)
        else:
            error = refused(lambda: read_piad_points((data, name)), name, *words)
            assert isinstance(error, FileFormatError) and error.line == line, (error.line, line, str(error))
            refused_or(lambda: read_cloud_with_labels((data, name)), name)


def test_piad_huge_and_empty_files(tmp_path, monkeypatch):
    """Over the byte cap: refused from the file size, before reading; empty: refused by name."""
    with attempt("PIAD point file"):
        path = tmp_path / "Point_Test_Bag_1.txt"
        path.write_text(("s Bag " + " ".join(["0.5"] * 20) + "\n") * 200)
        monkeypatch.setattr(piad_points_io, "DEFAULT_CLOUD_BYTES", 1000)
        with mock.patch.object(Path, "read_bytes", side_effect=AssertionError("read despite the cap")):
            refused(lambda: read_piad_points(path), str(path), "bytes, more than the 1,000 accepted")
        refused(lambda: read_piad_points((path.read_bytes(), "up.txt")), "up.txt", "more than the 1,000")
        empty = tmp_path / "empty.txt"
        empty.write_bytes(b"")
        refused(lambda: read_piad_points(empty), str(empty), "is empty")


# ===================================================================== LabelMe JSON


json_scalars = st.none() | st.booleans() | st.integers(-(10**30), 10**30) | st.floats() | st.text(max_size=8)
json_values = st.recursive(json_scalars, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4), max_leaves=12)
numbers = st.integers(-5000, 5000) | st.floats(-5000, 5000, allow_nan=False) | st.floats() | st.integers(-(10**400), 10**400)
corner_lists = st.one_of(
    st.lists(st.lists(numbers, min_size=2, max_size=2), min_size=2, max_size=2),
    st.lists(st.lists(numbers | json_scalars, min_size=1, max_size=3), min_size=0, max_size=3),
    json_values,
)
shapes = st.fixed_dictionaries(
    {},
    optional={
        "label": st.sampled_from(["object", "subject", "hand", "Object"]) | json_scalars,
        "points": corner_lists,
        "shape_type": st.sampled_from(["rectangle", "polygon"]) | json_scalars,
        "flags": json_values,
    },
)
sizes = st.integers(-3, 5000) | st.floats() | st.integers(10**6, 10**400) | json_scalars
labelme_docs = st.one_of(
    st.fixed_dictionaries(
        {"shapes": st.lists(shapes, max_size=4)},
        optional={"imageWidth": sizes, "imageHeight": sizes, "imageData": st.text(max_size=20), "version": st.text(max_size=5)},
    ),
    st.fixed_dictionaries({}, optional={"shapes": json_values, "imageWidth": sizes}),
    json_values,
)


def is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def finite_number(value) -> bool:
    if not is_number(value):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:
        return False


def labelme_oracle(doc):
    """What a LabelMe document means, from the format's rules alone: a BoxPair, or None when it is bad."""
    if not isinstance(doc, dict) or not isinstance(doc.get("shapes"), list):
        return None
    found = {}
    for shape in doc["shapes"]:
        if not isinstance(shape, dict):
            return None
        label = shape.get("label")
        if label not in ("object", "subject"):
            continue
        if label in found or shape.get("shape_type", "rectangle") != "rectangle":
            return None
        corners = shape.get("points")
        if not (isinstance(corners, list) and len(corners) == 2 and all(isinstance(c, list) and len(c) == 2 for c in corners)):
            return None
        if not all(finite_number(v) for c in corners for v in c):
            return None
        (xa, ya), (xb, yb) = ([float(v) for v in c] for c in corners)
        found[label] = (min(xa, xb), min(ya, yb), max(xa, xb), max(ya, yb))
    if "object" not in found:
        return None
    width, height = doc.get("imageWidth"), doc.get("imageHeight")
    size = None
    if width is not None or height is not None:
        if not all(finite_number(v) and 1 <= v <= boxes_io.MAX_IMAGE_SIDE for v in (width, height)):
            return None
        size = (int(width), int(height))
    return BoxPair(object=found["object"], subject=found.get("subject"), image_size=size)


@st.composite
def valid_labelme(draw):
    """A well-formed LabelMe document with its boxes: corners in any order, other shapes around them."""
    def box():
        x = draw(st.lists(st.floats(0, 4000, allow_nan=False), min_size=2, max_size=2))
        y = draw(st.lists(st.floats(0, 3000, allow_nan=False), min_size=2, max_size=2))
        return [[x[0], y[0]], [x[1], y[1]]], (min(x), min(y), max(x), max(y))

    obj_points, obj = box()
    shapes = [{"label": "object", "points": obj_points, "shape_type": "rectangle", "group_id": None, "flags": {}}]
    subject = None
    if draw(st.booleans()):
        sub_points, subject = box()
        shapes.append({"label": "subject", "points": sub_points})  # shape_type defaults to rectangle
    for _ in range(draw(st.integers(0, 2))):
        shapes.insert(draw(st.integers(0, len(shapes))), {"label": "hand", "points": [[1, 2], [3, 4], [5, 6]], "shape_type": "polygon"})
    doc = {"version": "4.5.6", "shapes": shapes, "imagePath": "../x.jpg", "imageData": draw(st.text(max_size=30))}
    size = None
    if draw(st.booleans()):
        size = (draw(st.integers(1, 4000)), draw(st.integers(1, 3000)))
        doc["imageWidth"], doc["imageHeight"] = size
    return doc, BoxPair(object=obj, subject=subject, image_size=size)


@fuzz(1000)
@given(labelme_docs, st.integers(0, 3))
@example({"shapes": [{"label": "object", "points": [["1", "2"], ["30", "40"]]}]}, 0)
@example({"shapes": [{"label": "object", "points": [[True, False], [30, 40]]}]}, 0)
@example({"shapes": [{"label": "object", "points": [[10**400, 2], [3, 4]]}]}, 0)
@example({"shapes": [{"label": "object", "points": [[1, 2], [3, 4]]}], "imageWidth": math.inf, "imageHeight": 5}, 0)
@example({"shapes": [{"label": "object", "points": [[1, 2], [3, 4]]}], "imageWidth": 0.5, "imageHeight": 0.5}, 0)
@example({"shapes": [{"label": "object", "points": [[1, 2], [3, 4]]}], "imageWidth": 10**400, "imageHeight": 10**400}, 0)
def test_labelme_random_documents(doc, encoding):
    name = "fuzzed_boxes.json"
    try:
        text = json.dumps(doc)
    except (ValueError, OverflowError):
        return  # not representable as JSON
    data = text.encode(("utf-8", "utf-8", "utf-16", "utf-32")[encoding])  # json reads all UTF encodings
    expected = labelme_oracle(doc)
    with attempt("LabelMe JSON"):
        got = refused_or(lambda: read_labelme_boxes((data, name)), name)
        assert got == expected, f"read {got}, the document says {expected}"
        if got is not None:
            # The boxes then go through check_boxes against an image; that never fails otherwise than by an IagError.
            width, height = got.image_size or (640, 480)
            refused_or(lambda: check_boxes(got, (width, height), name=name), name)


@fuzz(300)
@given(valid_labelme(), st.sampled_from(["utf-8", "utf-8-sig", "utf-16"]))
def test_labelme_valid_documents_round_trip(case, encoding):
    doc, expected = case
    name = "boxes_ok.json"
    with attempt("LabelMe JSON"):
        assert read_labelme_boxes((json.dumps(doc, indent=1).encode(encoding), name)) == expected


@fuzz(300)
@given(valid_labelme(), st.integers(0, 10**6), st.sampled_from([b"\xff", b"\xc3\x28", b"\x80\x80", b"\xfe"]))
@example(({"shapes": []}, BoxPair((0, 0, 1, 1))), 0, b"[" * 100_000)
@example(({"shapes": []}, BoxPair((0, 0, 1, 1))), 0, b'{"a":' * 50_000)
def test_labelme_broken_bytes(case, at, junk):
    doc, _ = case
    name = "broken_boxes.json"
    data = json.dumps(doc).encode("utf-8")
    at = at % (len(data) + 1)
    with attempt("LabelMe JSON"):
        if junk.startswith((b"[", b"{")):  # nesting deeper than any parser's stack
            refused(lambda: read_labelme_boxes((junk, name)), name, "not valid JSON")
            return
        refused(lambda: read_labelme_boxes((data[:at] + junk + data[at:], name)), name)
        if at < len(data):
            refused_or(lambda: read_labelme_boxes((data[:at], name)), name)  # truncated: at most a shorter valid doc


# ===================================================================== split lists


def _write_piad_cloud(path: Path, cls: str, n: int = 64, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    rows = []
    for p in rng.normal(size=(n, 3)):
        labels = np.zeros(17)
        labels[0] = rng.uniform()
        rows.append(f"shape{cls} {cls} " + " ".join(f"{v:.5f}" for v in (*p, *labels)))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(rows) + "\n")


PAIRS = (("Bag", "lift"), ("Chair", "sit"))


@pytest.fixture(scope="module")
def piad_tree(tmp_path_factory):
    """ROOT = .../Data with Seen/ holding two test pairs (synthetic files); lists are written per example."""
    root = tmp_path_factory.mktemp("lists") / "Data"
    files = {"Img": [], "Box": [], "Point": []}
    rng = np.random.default_rng(0)
    for k, (obj, aff) in enumerate(PAIRS):
        image = root / "Seen" / "Img" / "Test" / obj / aff / f"Img_Test_{obj}_{aff}_1.jpg"
        box = root / "Seen" / "Box" / "Test" / obj / aff / f"Img_Test_{obj}_{aff}_1.json"
        cloud = root / "Seen" / "Point" / "Test" / obj / f"Point_Test_{obj}_1.txt"
        image.parent.mkdir(parents=True, exist_ok=True)
        box.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(rng.integers(0, 256, size=(30, 40, 3), dtype=np.uint8)).save(image)
        box.write_text(json.dumps({"shapes": [{"label": "object", "points": [[5, 5], [35, 25]]}], "imageWidth": 40, "imageHeight": 30}))
        _write_piad_cloud(cloud, obj, seed=k)
        for kind, path in (("Img", image), ("Box", box), ("Point", cloud)):
            files[kind].append(path)
    return root, files


def line_variants(root: Path, path: Path) -> dict[str, str]:
    """Ways a list line may name ``path`` that must all resolve to it."""
    relative = path.relative_to(root).as_posix()  # Seen/Img/...
    return {
        "relative": relative,
        "Data prefix": f"Data/{relative}",  # the authors' lines
        "renamed root": f"PIAD_v2/{relative}",
        "absolute": str(path),
        "dot": f"./{relative}",
        "backslashes": relative.replace("/", "\\"),
        "padded": f"  {relative}\t",
    }


BAD_LINES = [
    "Seen/Img/Test/Bag/lift/Img_Test_Bag_lift_9.jpg",  # missing file
    "../../etc/passwd",
    "/etc/passwd",
    "x" * 300,  # longer than a file name may be
    "a\x00b",
    "Seen/Img/Test/Bag",  # a folder
    "Data/Seen/Point/Test/Bag/Point_Test_Bag_1.txt",  # a real file, of another kind but in the Point list
]


@st.composite
def split_lists(draw, files):
    """Img / Box / Point test lists: ``(texts, order)``.

    ``texts[kind]`` is the list file's bytes (None: no such list); ``order``
    is the pairs (indices into the tree's files) that the lists name, line by
    line, when all three are readable and agree (or when there is no list at
    all, the pairs found by name); None when they must be refused.
    """
    root = files[0]
    texts: dict[str, bytes | None] = {}
    orders = []
    for kind in ("Img", "Box", "Point"):
        lines, pair_of_line, order = [], [], list(range(len(files[1][kind])))
        for pair, path in enumerate(files[1][kind]):
            for _ in range(draw(st.integers(0, 1))):
                lines.append(draw(st.sampled_from(["", "   "])))
                pair_of_line.append(None)
            lines.append(draw(st.sampled_from(sorted(line_variants(root, path).values()))))
            pair_of_line.append(pair)
        damage = draw(st.sampled_from(["none", "none", "none", "bad line", "extra line", "swap", "drop", "random", "non-utf8", "missing"]))
        if damage == "bad line":
            at = draw(st.integers(0, len(lines) - 1))
            lines[at] = draw(st.sampled_from(BAD_LINES) | st.text(st.characters(blacklist_categories=("Cs",)), min_size=1, max_size=40))
            pair = pair_of_line[at]
            # Random text may be blank (skipped), or happen to name the file it replaced; anything else breaks the pairs.
            same = {v.strip() for v in line_variants(root, files[1][kind][pair]).values()} if pair is not None else {""}
            if lines[at].strip() not in same:
                order = None
        elif damage == "extra line":
            lines.insert(draw(st.integers(0, len(lines))), draw(st.sampled_from(BAD_LINES)))
            order = None
        elif damage == "swap":
            lines, order = [line for line in lines if line.strip()][::-1], order[::-1]
        elif damage == "drop":
            lines, order = [line for line in lines if line.strip()][1:], order[1:]
        newline = draw(st.sampled_from(["\n", "\r\n"]))
        data = (newline.join(lines) + newline).encode("utf-8")
        if damage == "random":
            data, order = draw(st.binary(max_size=200)), None
        elif damage == "non-utf8":
            data, order = data[:5] + b"\xff\xfe" + data[5:], None
        elif damage == "missing":
            data, order = None, None
        texts[kind] = data
        orders.append(order)
    if all(data is None for data in texts.values()):
        return texts, list(range(len(files[1]["Img"])))  # no lists at all: the pairs come from the file names, in order
    agreed = orders[0] if all(o is not None and o == orders[0] for o in orders) and orders[0] else None
    return texts, agreed


def write_lists(root: Path, texts: dict[str, bytes | None]) -> dict[str, Path]:
    paths = {}
    for kind, data in texts.items():
        path = root / "Seen" / f"{kind}_Test.txt"
        path.unlink(missing_ok=True)
        if data is not None:
            path.write_bytes(data)
        paths[kind] = path
    return paths


@fuzz(200)
@given(st.data())
def test_split_lists(piad_tree, data):
    root, files = piad_tree
    texts, order = data.draw(split_lists(piad_tree))
    paths = write_lists(root, texts)
    named = [str(p) for p in paths.values()] + [str(p) for group in files.values() for p in group]
    with attempt("split lists"):
        try:
            dataset = PiadDataset(root, "Seen", "test")
        except DatasetError as exc:
            message = str(exc)
            assert any(p in message for p in named) or "/etc/passwd" in message or str(root) in message, message
            assert order is None, f"valid lists refused: {message}"
        else:
            assert order is not None, "damaged lists were accepted"
            images = [Path(dataset[i]["image_path"]) for i in range(len(dataset))]
            clouds = [Path(dataset[i]["cloud_paths"][0]) for i in range(len(dataset))]
            # Exactly the pairs the lists name, in their order: never a wrong pairing.
            assert images == [files["Img"][i] for i in order] and clouds == [files["Point"][i] for i in order]
        # The explorer's light index of the same tree: refuses, or lists only the tree's own files.
        try:
            catalog = DatasetCatalog.scan(root, "Seen")
        except IagError as exc:
            assert str(root) in str(exc), str(exc)
        else:
            assert {item.path for item in catalog.images} <= set(files["Img"])
            assert {item.path for item in catalog.clouds} <= set(files["Point"])
            if order is not None:
                assert [item.path for item in catalog.images] == [files["Img"][i] for i in order]
                assert [item.paired_cloud for item in catalog.images] == [files["Point"][i] for i in order]


# ===================================================================== images


SAVE_FORMATS = {"JPEG": ".jpg", "PNG": ".png", "WEBP": ".webp", "BMP": ".bmp", "GIF": ".gif", "TIFF": ".tif"}
LOSSLESS = {"PNG", "BMP", "TIFF"}


def encode_image(pixels: np.ndarray, fmt: str) -> bytes:
    buffer = io.BytesIO()
    image = Image.fromarray(pixels)
    image.save(buffer, format=fmt, **({"lossless": True} if fmt == "WEBP" else {}))
    return buffer.getvalue()


def png_chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)


def claimed_size_image(fmt: str, width: int, height: int) -> bytes:
    """A small file whose header claims ``width x height`` pixels."""
    if fmt == "PNG":
        header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
        return b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", header) + png_chunk(b"IDAT", zlib.compress(b"\0" * 64)) + png_chunk(b"IEND", b"")
    if fmt == "BMP":
        dib = struct.pack("<IiiHHIIiiII", 40, width, height, 1, 24, 0, 0, 2835, 2835, 0, 0)
        body = b"\0" * 64
        return b"BM" + struct.pack("<IHHI", 14 + len(dib) + len(body), 0, 0, 14 + len(dib)) + dib + body
    if fmt == "GIF":
        width, height = min(width, 65535), min(height, 65535)
        screen = b"GIF89a" + struct.pack("<HHBBB", width, height, 0x80, 0, 0) + b"\0\0\0\xff\xff\xff"
        frame = b"," + struct.pack("<HHHHB", 0, 0, width, height, 0) + b"\x02\x02\x44\x01\x00"
        return screen + frame + b";"
    if fmt == "JPEG":
        width, height = min(width, 65535), min(height, 65535)
        sof = b"\xff\xc0" + struct.pack(">HBHHB", 17, 8, height, width, 3) + b"\x01\x11\x00\x02\x11\x00\x03\x11\x00"
        return b"\xff\xd8" + sof + b"\xff\xd9"
    if fmt == "WEBP":
        width, height = min(width, 1 << 24), min(height, 1 << 24)
        body = b"VP8X" + struct.pack("<I", 10) + b"\0\0\0\0" + (width - 1).to_bytes(3, "little") + (height - 1).to_bytes(3, "little")
        return b"RIFF" + struct.pack("<I", 4 + len(body)) + b"WEBP" + body
    raise ValueError(fmt)


class Decoded(BaseException):
    """Pixel data was decoded although the header's size is over the cap."""


@fuzz(500)
@given(
    hnp.arrays(np.uint8, st.tuples(st.integers(1, 40), st.integers(1, 40), st.just(3))),
    st.sampled_from(sorted(SAVE_FORMATS)),
    st.sampled_from(["none", "truncate", "flip", "append", "prefix"]),
    st.data(),
)
def test_images(pixels, fmt, damage, data):
    name = f"fuzzed{SAVE_FORMATS[fmt]}"
    original = encode_image(pixels, fmt)
    full = Image.open(io.BytesIO(original)).convert("RGB")
    blob = original
    if damage == "truncate":
        blob = original[: data.draw(st.integers(0, len(original) - 1))]
    elif damage == "flip":
        mutable = bytearray(original)
        for at in data.draw(st.lists(st.integers(0, len(original) - 1), min_size=1, max_size=8)):
            mutable[at] ^= data.draw(st.integers(1, 255))
        blob = bytes(mutable)
    elif damage == "append":
        blob = original + data.draw(st.binary(min_size=1, max_size=100))
    elif damage == "prefix":
        blob = data.draw(st.binary(min_size=1, max_size=50)) + original
    with attempt("image"):
        image = refused_or(lambda: load_image((blob, name)), name)
        if damage in ("none", "append"):
            assert image is not None, "a valid image (perhaps with bytes after its end) was refused"
        if image is None:
            return
        assert image.mode == "RGB" and image.size[0] >= 1 and image.size[1] >= 1
        if damage in ("none", "append", "truncate"):
            # A truncated file may still hold the whole image (e.g. only a trailer cut); then it must be the image.
            assert image.size == full.size
            if fmt in LOSSLESS or damage == "truncate":
                np.testing.assert_array_equal(np.asarray(image), np.asarray(full))
            if fmt in LOSSLESS:
                np.testing.assert_array_equal(np.asarray(image), pixels)


@fuzz(400)
@given(st.binary(max_size=800), st.sampled_from([".jpg", ".jpeg", ".png", ".webp", ".gif", ".JPG", ".txt", ""]))
@example(b"\x89PNG\r\n\x1a\n", ".png")
@example(b"\xff\xd8\xff", ".jpg")
@example(b"RIFF\x00\x00\x00\x00WEBPVP8 ", ".webp")
def test_random_bytes_as_images(blob, suffix):
    name = f"upload{suffix}"
    with attempt("image"):
        refused_or(lambda: load_image((blob, name)), name)
        refused_or(lambda: read_image_upload(blob, f"../../{name}"), name)


def claimed_size(fmt: str, width: int, height: int) -> tuple[int, int]:
    """The size :func:`claimed_size_image` writes in the header (GIF and JPEG hold 16 bits per side)."""
    if fmt in ("GIF", "JPEG"):
        return min(width, 65535), min(height, 65535)
    return width, height


@fuzz(300)
@given(st.sampled_from(["PNG", "BMP", "GIF", "JPEG", "WEBP"]), st.integers(1, 100_000), st.integers(1, 100_000))
@example("PNG", 100_000, 100_000)
@example("BMP", 100_000, 100_000)
@example("GIF", 65535, 65535)
@example("JPEG", 65535, 65535)
@example("WEBP", 100_000, 100_000)
def test_decompression_bombs(fmt, width, height):
    from PIL import WebPImagePlugin

    name = f"bomb.{fmt.lower()}"
    blob = claimed_size_image(fmt, width, height)
    claimed = claimed_size(fmt, width, height)
    with attempt("image"):
        if claimed[0] * claimed[1] > 20_000_000:
            # Over the pixel cap: refused from the header, the pixels never decoded.
            # (PIL cannot open a WebP holding only a VP8X header: refused, but not for its size.)
            words = ("pixels",) if fmt != "WEBP" else ()
            with mock.patch.object(ImageFile.ImageFile, "load", side_effect=Decoded(name)), \
                    mock.patch.object(WebPImagePlugin.WebPImageFile, "load", side_effect=Decoded(name)):
                refused(lambda: load_image((blob, name), max_pixels=20_000_000), name, *words)
                if fmt in ("PNG", "JPEG", "WEBP"):  # the formats the explorer takes
                    refused(lambda: read_image_upload(blob, name), name, *words)
        else:
            image = refused_or(lambda: load_image((blob, name)), name)
            if image is not None:
                assert image.size == claimed


# ===================================================================== clouds


cloud_arrays = hnp.arrays(np.float32, st.tuples(st.integers(3, 120), st.just(3)), elements=finite32)


def ascii_ply(points: np.ndarray, faces=None) -> bytes:
    lines = ["ply", "format ascii 1.0", f"element vertex {len(points)}", "property float x", "property float y", "property float z"]
    if faces is not None:
        lines += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
    lines.append("end_header")
    lines += [" ".join(fmt(v) for v in p) for p in points]
    if faces is not None:
        lines += ["3 " + " ".join(str(int(i)) for i in f) for f in faces]
    return ("\n".join(lines) + "\n").encode()


def binary_ply(points: np.ndarray) -> bytes:
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(points)}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    )
    return header.encode() + points.astype("<f4").tobytes()


def write_point_cloud(points: np.ndarray, suffix: str, variant: int) -> bytes:
    """``points`` in one of the formats, written so that they read back exactly."""
    if suffix in (".xyz", ".txt"):
        sep = (" ", ",", "\t")[variant % 3]
        extra = [sep + "1" + sep + "0.5"] if variant % 2 else [""]
        head = "# scan\n\n" if variant % 4 == 1 else ""
        return (head + "\n".join(sep.join(fmt(v) for v in p) + extra[0] for p in points) + "\n").encode()
    if suffix == ".npy":
        array = (points, points.T.copy(), points[None], np.hstack([points, points]))[variant % 4]
        if len(points) == 3 and variant % 4 in (1, 3):
            array = points  # [3, 3] is read as [N, 3], and [3, 6] as [3, N] (documented order)
        buffer = io.BytesIO()
        np.save(buffer, array.astype((np.float32, np.float64)[variant % 2]))
        return buffer.getvalue()
    if suffix == ".npz":
        buffer = io.BytesIO()
        if variant % 2:
            np.savez_compressed(buffer, points=points, heatmap=np.zeros(len(points)))
        else:
            np.savez(buffer, only=points)
        return buffer.getvalue()
    if suffix == ".ply":
        return ascii_ply(points) if variant % 2 else binary_ply(points)
    if suffix == ".obj":
        return ("".join(f"v {fmt(p[0])} {fmt(p[1])} {fmt(p[2])}\n" for p in points)).encode()
    if suffix == ".glb":
        return trimesh.PointCloud(points.astype(np.float64)).export(file_type="glb")
    raise ValueError(suffix)


POINT_FORMATS = (".xyz", ".txt", ".npy", ".npz", ".ply", ".obj", ".glb")
MESH_FORMATS = (".ply", ".obj", ".off", ".stl", ".glb")


@st.composite
def meshes(draw):
    """A small mesh of random triangles with positive area."""
    n = draw(st.integers(3, 30))
    vertices = draw(hnp.arrays(np.float64, (n, 3), elements=st.floats(-100, 100, allow_nan=False)))
    faces = draw(hnp.arrays(np.int64, st.tuples(st.integers(1, 20), st.just(3)), elements=st.integers(0, n - 1)))
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    if not mesh.area > 1e-3:
        vertices = np.vstack([vertices, [[0, 0, 0], [1, 0, 0], [0, 1, 0]]])
        faces = np.vstack([faces, [[n, n + 1, n + 2]]])
        mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    return mesh


def damaged(data: bytes, damage: str, draw) -> bytes:
    if damage == "truncate":
        return data[: draw(st.integers(0, max(0, len(data) - 1)))]
    if damage == "flip":
        mutable = bytearray(data)
        for at in draw(st.lists(st.integers(0, len(data) - 1), min_size=1, max_size=6)):
            mutable[at] ^= draw(st.integers(1, 255))
        return bytes(mutable)
    if damage == "random":
        return draw(st.binary(max_size=600))
    return data


def check_cloud(result, name: str, max_points: int) -> None:
    """What any accepted cloud must be, whatever the input."""
    assert result.dtype == np.float32 and result.ndim == 2 and result.shape[1] == 3, name
    assert 3 <= result.shape[0] <= max_points and np.isfinite(result).all(), name


@fuzz(800)
@given(cloud_arrays, st.sampled_from(POINT_FORMATS), st.integers(0, 7),
       st.sampled_from(["none", "none", "truncate", "flip", "random", "nan", "cap"]), st.data())
def test_point_clouds_every_format(points, suffix, variant, damage, data):
    name = f"fuzzed{suffix}"
    if damage == "nan":
        points = points.copy()
        points[data.draw(st.integers(0, len(points) - 1)), data.draw(st.integers(0, 2))] = data.draw(st.sampled_from([np.nan, np.inf, -np.inf]))
    blob = damaged(write_point_cloud(points, suffix, variant), damage, data.draw)
    max_points = data.draw(st.integers(3, len(points) - 1)) if damage == "cap" and len(points) > 3 else 10_000
    with attempt("cloud"):
        if damage == "none":
            got = read_cloud((blob, name), max_points=max_points)
            np.testing.assert_array_equal(got, points, err_msg=f"{name} variant {variant}")
        elif damage == "nan":
            refused(lambda: read_cloud((blob, name)), name, "NaN or infinite")
        elif damage == "cap" and max_points < len(points):
            refused(lambda: read_cloud((blob, name), max_points=max_points), name, f"more than the {max_points:,}")
        else:
            result = refused_or(lambda: read_cloud((blob, name), max_points=max_points), name)
            if result is not None:
                check_cloud(result, name, max_points)
        refused_or(lambda: read_cloud_upload(blob, f"../{name}", ("upload", 0, name)), name)


@fuzz(400)
@given(meshes(), st.sampled_from(MESH_FORMATS), st.sampled_from(["none", "truncate", "flip", "random", "nan"]), st.integers(3, 500), st.data())
def test_meshes_every_format(mesh, suffix, damage, samples, data):
    name = f"fuzzed_mesh{suffix}"
    if damage == "nan":  # on a vertex of a face, so that every format keeps it
        mesh = mesh.copy()
        mesh.vertices[mesh.faces[0][0], data.draw(st.integers(0, 2))] = data.draw(st.sampled_from([np.nan, np.inf, -np.inf]))
    with np.errstate(all="ignore"):  # trimesh computes normals on export
        blob = mesh.export(file_type=suffix[1:])
    blob = blob.encode() if isinstance(blob, str) else blob
    blob = damaged(blob, damage, data.draw)
    with attempt("mesh"):
        if damage == "nan":
            refused(lambda: read_cloud((blob, name), mesh_samples=samples), name, "NaN or infinite")
            return
        result = refused_or(lambda: read_cloud((blob, name), mesh_samples=samples), name)
        if damage == "none":
            assert result is not None, f"{name}: a valid mesh was refused"
            assert result.shape == (samples, 3)
            low, high = mesh.bounds
            slack = 1e-4 * max(1.0, float(np.abs(mesh.bounds).max()))
            assert (result >= low - slack).all() and (result <= high + slack).all(), "samples off the mesh"
        elif result is not None:
            check_cloud(result, name, 500_000)


def huge_header(suffix: str, count: int, padding: int) -> bytes:
    """A small file whose header claims ``count`` vertices (and faces), after ``padding`` bytes of comments."""
    if suffix == ".ply":
        comments = "".join(f"comment {'x' * 60}\n" for _ in range(padding // 69))
        return (
            f"ply\nformat ascii 1.0\n{comments}element vertex {count}\nproperty float x\nproperty float y\n"
            f"property float z\nelement face {count}\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"
        ).encode()
    if suffix == ".off":
        comments = "".join(f"# {'x' * 60}\n" for _ in range(padding // 63))
        return f"OFF\n{comments}{count} {count} 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n".encode()
    if suffix == ".glb":
        doc = {
            "asset": {"version": "2.0"},
            "buffers": [{"byteLength": 36}],
            "bufferViews": [{"buffer": 0, "byteLength": 36}],
            "accessors": [{"bufferView": 0, "componentType": 5126, "count": count, "type": "VEC3"}],
            "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
            "nodes": [{"mesh": 0}],
            "scenes": [{"nodes": [0]}],
        }
        text = json.dumps(doc).encode()
        text += b" " * (-len(text) % 4)
        body = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], "<f4").tobytes()
        chunks = struct.pack("<I4s", len(text), b"JSON") + text + struct.pack("<I4s", len(body), b"BIN\0") + body
        return b"glTF" + struct.pack("<II", 2, 12 + len(chunks)) + chunks
    if suffix == ".stl":
        triangle = struct.pack("<12fH", *([0.0] * 3 + [0, 0, 0, 1, 0, 0, 0, 1, 0]), 0)
        return b"\0" * 80 + struct.pack("<I", count) + triangle
    raise ValueError(suffix)


class Loaded(BaseException):
    """trimesh was asked to load a mesh whose header is over the cap."""


@fuzz(200)
@given(st.sampled_from([".ply", ".off", ".glb", ".stl"]), st.integers(5_000_001, 2**32 - 1), st.sampled_from([0, 0, 2_000, 100_000]))
@example(".ply", 10**10, 100_000)
@example(".off", 10**10, 2_000)
def test_mesh_headers_claiming_huge_counts(suffix, count, padding):
    name = f"huge{suffix}"
    blob = huge_header(suffix, count, padding)
    with attempt("mesh"):
        if suffix == ".stl":
            # A binary STL's count must match its length; one that does not is not loaded as that many triangles.
            result = refused_or(lambda: read_cloud((blob, name)), name)
            assert result is None or result.shape[0] <= 500_000
            return
        with mock.patch.object(trimesh, "load", side_effect=Loaded(name)):
            refused(lambda: read_cloud((blob, name)), name, f"{count:,}", "more than the 5,000,000 accepted")


@fuzz(100)
@given(st.integers(2_000_000, 10**12), st.sampled_from([np.float32, np.float64]), st.sampled_from(["points.npy", "scan.npy"]))
def test_compressed_arrays_claiming_many_points(count, dtype, member):
    """An .npz member is refused from its header when it would decompress past the byte cap.

    (Zeros compress about 1000:1: a 20 MB upload could otherwise unpack to 20 GB.)
    """
    name = "zeros.npz"
    buffer = io.BytesIO()
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": np.dtype(dtype).str, "fortran_order": False, "shape": (count, 3)})
    with zipfile_of_npy(buffer) as add:
        add(member, header.getvalue() + b"\0" * 1024)  # the data is cut short: only the header may be read
    blob = buffer.getvalue()
    unpacked = count * 3 * np.dtype(dtype).itemsize
    with attempt("cloud"):
        refused(lambda: read_cloud_upload(blob, name, ("upload", 0, name)), name, "more than the 20,000,000")
        if unpacked > piad_points_io.DEFAULT_CLOUD_BYTES:
            refused(lambda: read_cloud((blob, name)), name, f"{unpacked:,} bytes")
        else:
            refused(lambda: read_cloud((blob, name)), name)


@contextlib.contextmanager
def zipfile_of_npy(buffer):
    import zipfile

    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        yield archive.writestr


# ===================================================================== box strings


numbers_text = st.floats(-1e6, 1e6, allow_nan=False).map(repr) | st.integers(-5000, 5000).map(str)


@fuzz(1000)
@given(st.text(st.characters(blacklist_categories=("Cs",)), max_size=60) | st.text("0123456789.,;-+e nai", max_size=40))
@example("1,2,3,4;")
@example("1,2,3,4;5,6,7,8;9,10,11,12")
@example("nan,1,2,3")
@example(";")
def test_box_strings_random(text):
    with attempt("box string"):
        try:
            pair = parse_box_string(text)
        except InputError as exc:
            assert str(exc).startswith("box string"), str(exc)
            return
        for box in (pair.object, pair.subject):
            if box is not None:
                assert len(box) == 4 and all(math.isfinite(v) for v in box)


@fuzz(500)
@given(st.lists(numbers_text, min_size=4, max_size=4), st.none() | st.lists(numbers_text, min_size=4, max_size=4),
       st.sampled_from([",", ", ", " ,"]), st.booleans())
def test_box_strings_round_trip(obj, sub, comma, trailing):
    text = comma.join(obj) + ((";" + comma.join(sub)) if sub else "") + (";" if trailing else "")
    with attempt("box string"):
        pair = parse_box_string(f" {text} ")
        assert pair.object == tuple(float(v) for v in obj)
        assert pair.subject == (tuple(float(v) for v in sub) if sub else None)


@fuzz(800)
@given(st.lists(st.floats() | st.integers(-10**6, 10**6), min_size=4, max_size=4), st.integers(1, 5000), st.integers(1, 5000))
def test_check_box(box, width, height):
    with attempt("box string"):
        try:
            x1, y1, x2, y2 = check_box(box, (width, height), "object box")
        except InputError as exc:
            assert "object box" in str(exc)
            return
        assert 0 <= x1 < x2 <= width and 0 <= y1 < y2 <= height
        tol_x, tol_y = max(5.0, 0.02 * width), max(5.0, 0.02 * height)
        assert box[0] >= -tol_x and box[2] <= width + tol_x and box[1] >= -tol_y and box[3] <= height + tol_y
        assert (x1, y1, x2, y2) == (min(max(box[0], 0), width), min(max(box[1], 0), height),
                                    min(max(box[2], 0), width), min(max(box[3], 0), height))


# ===================================================================== checkpoints


@pytest.fixture(scope="module")
def real_checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    model = IAG(TINY)
    path = tmp_path_factory.mktemp("ckpt") / "real.pt"
    iag.save_checkpoint(path, model, epoch=3)
    return path, path.read_bytes(), model


class Payload:
    """Pickles as a call that creates ``marker``: what a malicious checkpoint would do."""

    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return (os.makedirs, (self.marker,))


@fuzz(300)
@given(st.sampled_from(["random", "random_zip_magic", "random_pickle_magic", "truncate", "flip"]), st.data())
def test_checkpoint_files_damaged(real_checkpoint, tmp_path_factory, kind, data):
    path, original, _ = real_checkpoint
    target = tmp_path_factory.getbasetemp() / "fuzzed_checkpoint.pt"
    if kind == "random":
        blob = data.draw(st.binary(max_size=2000))
    elif kind == "random_zip_magic":
        blob = b"PK\x03\x04" + data.draw(st.binary(max_size=2000))
    elif kind == "random_pickle_magic":
        blob = b"\x80" + data.draw(st.binary(max_size=2000))
    elif kind == "truncate":
        blob = original[: data.draw(st.integers(0, len(original) - 1))]
    else:
        mutable = bytearray(original)
        for at in data.draw(st.lists(st.integers(0, len(original) - 1), min_size=1, max_size=10)):
            mutable[at] ^= data.draw(st.integers(1, 255))
        blob = bytes(mutable)
    target.write_bytes(blob)
    with attempt("checkpoint"):
        if kind == "truncate":
            refused(lambda: read_checkpoint(target), str(target))
        else:
            checkpoint = refused_or(lambda: read_checkpoint(target), str(target))
            if checkpoint is not None:
                refused_or(lambda: iag.load_model(target), str(target))


@st.composite
def wrong_checkpoints(draw, state: dict):
    """A checkpoint dict with wrong keys, shapes, types or config; and whether it must still load."""
    keys = sorted(state)
    model = dict(state)
    config = TINY.to_dict()
    payload: dict = {"model": model, "config": config, "Epoch": 1}
    kind = draw(st.sampled_from(["drop", "extra", "reshape", "not tensor", "key type", "config value", "config field",
                                 "model value", "top", "ddp prefix", "unused fc", "dtype"]))
    loads = False
    if kind == "drop":
        for key in draw(st.lists(st.sampled_from(keys), min_size=1, max_size=5, unique=True)):
            del model[key]
    elif kind == "extra":
        model[draw(st.text(min_size=1, max_size=20).filter(lambda k: k not in state and not k.startswith("img_encoder.model.fc.")))] = torch.zeros(2)
    elif kind == "reshape":
        key = draw(st.sampled_from(keys))
        model[key] = torch.zeros(*[s + 1 for s in state[key].shape] or [2])
    elif kind == "not tensor":
        model[draw(st.sampled_from(keys))] = draw(st.sampled_from([1, 2.5, "x", None, [1, 2], {"a": 1}]))
    elif kind == "key type":
        model[draw(st.sampled_from([1, 2.5, None, True, (1, 2)]))] = torch.zeros(1)
    elif kind == "config value":
        field = draw(st.sampled_from(sorted(config)))
        config[field] = draw(json_scalars | st.sampled_from([0, -1, 10**12, 1e9, 3, "resnet50"]))
        # Only the very same config must load: True == 1 and 1 == 1.0 in Python, but a flag given as a number,
        # or a count or temperature given as true, may be refused.
        loads = config == TINY.to_dict() and type(config[field]) is type(TINY.to_dict()[field])
    elif kind == "config field":
        config[draw(st.text(min_size=1, max_size=8).filter(lambda k: k not in config))] = 1
    elif kind == "model value":
        payload["model"] = draw(json_values)
    elif kind == "top":
        payload = draw(json_values)
    elif kind == "ddp prefix":
        payload["model"] = {f"module.{k}": v for k, v in model.items()}
        loads = True
    elif kind == "unused fc":
        model["img_encoder.model.fc.weight"] = torch.zeros(3, 3)
        loads = True
    elif kind == "dtype":
        key = draw(st.sampled_from([k for k in keys if state[k].is_floating_point()]))
        model[key] = state[key].to(draw(st.sampled_from([torch.float64, torch.float16])))
        loads = True
    return payload, kind, loads


@fuzz(150)
@given(st.data())
def test_checkpoints_with_wrong_contents(real_checkpoint, tmp_path_factory, data):
    _, _, model = real_checkpoint
    state = model.state_dict()
    payload, kind, loads = data.draw(wrong_checkpoints(state))
    target = tmp_path_factory.getbasetemp() / "wrong_checkpoint.pt"
    torch.save(payload, target)
    with attempt("checkpoint"):
        loaded = refused_or(lambda: iag.load_model(target), str(target))
        if loads:
            assert loaded is not None, f"{kind}: a usable checkpoint was refused"
        if loaded is not None:
            # Only harmless differences load, and then the weights are the file's.
            assert kind in ("ddp prefix", "unused fc", "dtype", "config value"), kind
            saved = {k.removeprefix("module."): v for k, v in payload["model"].items()}
            got = loaded.state_dict()
            assert all(torch.equal(got[k], saved[k].to(v.dtype)) for k, v in state.items())


@fuzz(60)
@given(st.sampled_from(["top", "in model", "in config", "in a list", "in rng"]), st.booleans())
def test_checkpoints_carrying_code(real_checkpoint, tmp_path_factory, where, legacy):
    _, _, model = real_checkpoint
    base = tmp_path_factory.getbasetemp()
    marker = base / "code_ran"
    target = base / "malicious.pt"
    evil = Payload(str(marker))
    state = dict(model.state_dict())
    payload = {
        "top": evil,
        "in model": {"model": {**state, "x": evil}},
        "in config": {"model": state, "config": {"dim": evil}},
        "in a list": {"model": state, "metrics": [1, 2, evil]},
        "in rng": {"model": state, "rng": {"state": evil}},
    }[where]
    torch.save(payload, target, _use_new_zipfile_serialization=not legacy)
    with attempt("checkpoint"):
        refused(lambda: iag.load_model(target), str(target), "refused", "pickled")
        assert not marker.exists(), "the pickled code ran"
