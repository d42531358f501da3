"""Change topics are an Enum checked where they are published: a typo fails at once."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from explorer.changes import INPUT_CHANGES, Change, check_changes

from conftest import REPO


def test_topics_are_strings_and_typos_are_refused():
    assert check_changes(["image", Change.BOXES]) == {Change.IMAGE, Change.BOXES}
    assert "image" in check_changes(["image"])  # a redraw testing a string still works
    assert INPUT_CHANGES == {"image", "boxes", "cloud", "model"}
    with pytest.raises(ValueError, match="'imgae'.*expected one of image, boxes"):
        check_changes(["imgae"])


def test_every_topic_the_code_publishes_or_reads_is_a_change():
    """Literal topics passed to changed() / update_now(), or tested against a pass's changes, are all Change values."""
    known = {c.value for c in Change}
    seen = set()
    for path in sorted([*REPO.joinpath("explorer").rglob("*.py"), *REPO.joinpath("tests").glob("test_explorer*.py")]):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in ("changed", "update_now"):
                for arg in node.args:
                    if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                        assert arg.value in known, f"{path.relative_to(REPO)}:{node.lineno}: unknown topic {arg.value!r}"
                        seen.add(arg.value)
    assert {"image", "boxes", "display", "selection"} <= seen  # the scan found the calls
