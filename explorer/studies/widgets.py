"""Controls the study tabs share: the table that follows a study, the hand-picked set, the status line.
"""

from __future__ import annotations

from collections.abc import Callable

import viser


from explorer.panels import escape_markdown, user_event
from explorer.session import ClientSession
from explorer.studies.layout import MAX_CELLS
from explorer.studies.requests import Study
from explorer.studies.controller import StudyState, study_state
from explorer.studies.titles import format_seconds


def follow_study_table(session: ClientSession, kind: str, show: Callable[[Study], None]) -> None:
    """Call ``show(study)`` on each redraw that brings a new study of ``kind``."""
    studies = study_state(session)
    shown_version = [-1]

    @session.on_redraw
    def _(changes: frozenset[str]) -> None:
        study, version = studies.study, studies.version
        if version == shown_version[0]:
            return
        shown_version[0] = version
        if study is not None and study.kind == kind:
            show(study)


class HandPicked:
    """The "chosen by hand" list of a study panel: items added one by one, shown in a markdown line.

    ``key(item)`` tells items apart (``None``: every addition counts) and
    ``name(item)`` labels one; names never hold a backtick (``safe_name``).
    """

    def __init__(self, session: ClientSession, listed: viser.GuiMarkdownHandle, noun: str,
                 name: Callable[[object], str], key: Callable[[object], object] | None = None) -> None:
        self.items: list = []
        self._session, self._listed, self._noun = session, listed, noun
        self._name, self._key = name, key
        self.show()

    def show(self) -> None:
        names = ", ".join(f"`{self._name(item)}`" for item in self.items)
        self._listed.content = f"{len(self.items)} chosen: {names}" if self.items else f"No {self._noun} chosen yet."

    def add(self, item) -> None:
        if self._key is not None and any(self._key(old) == self._key(item) for old in self.items):
            return
        if len(self.items) >= MAX_CELLS:
            self._session.notify("List full", f"at most {MAX_CELLS} {self._noun}s in a study")
            return
        self.items.append(item)
        self.show()

    def clear(self) -> None:
        self.items.clear()
        self.show()

    def wire(self, how: viser.GuiDropdownHandle, count: viser.GuiSliderHandle, clear: viser.GuiButtonHandle) -> None:
        """Clear on the clear button; the count slider is off while the set is chosen by hand."""
        clear.on_click(lambda event: self.clear())

        @how.on_update
        def _(event) -> None:
            if user_event(event):
                count.disabled = how.value == "chosen by hand"


def study_status(studies: StudyState) -> str:
    study, problem = studies.study, studies.problem
    lines = []
    if study is None:
        lines.append("Showing the **main view**. Run a study below: its copies replace the main view in the scene.")
    else:
        model = f" · model `{study.model}`" if study.model else ""
        lines.append(
            f"Showing **{study.kind}**: {escape_markdown(study.title)}  \n"
            f"{len(study.cells)} copies · server **{format_seconds(study.seconds)}** "
            f"(grounding {format_seconds(study.ground_seconds)}){model}"
        )
    if problem:
        lines.append(f"**Not run:** {escape_markdown(problem)}")
    return "\n\n".join(lines)
