"""What a first-time user meets, without a browser: an upload's unknown affordance, boxes that explain themselves,
plain words first, controls that show what they do, the photo-hidden line, and going back to one's own input."""

from __future__ import annotations

import io
import json
import re
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from iag.constants import AFFORDANCE_INDEX, AFFORDANCES
from iag.errors import FileFormatError, InputError
from iag.evaluation.metrics import per_sample_metrics

from explorer.changes import Change
from explorer.glossary import TERMS, term
from explorer.headless import headless_session
from explorer.panels.boxes import BOXES_EXPLAINED, boxes_note, drawing_label
from explorer.panels.compare import NEEDS_AFFORDANCE, metrics_text
from explorer.panels.grounding import answer_text, photo_decides_text, share_above
from explorer.panels.orientation import cloud_orientation
from explorer.panels.results.charts import fit_axis_to_data
from explorer.panels.results.ranking import scrolling_table, short_cloud_name, wrappable
from explorer.panels.results.sources import ResultsSources
from explorer.panels.uploads import image_loaded_text
from explorer.saved_input import restore_input, save_input
from explorer.session import ClientSession
from explorer.state import IMAGE_AFFORDANCE, UNKNOWN_AFFORDANCE, ExplorerState
from explorer.studies.choosing import shortfall_note
from explorer.uploads import MAX_UPLOAD_BYTES, read_boxes_upload, read_cloud_upload, read_image_upload

from test_explorer_state import SAMPLES, _state_on, checkpoint, context, tree  # noqa: F401 (fixtures)

pytestmark = pytest.mark.usefixtures("app_threads")


def png(size=(96, 64), seed: int = 0) -> bytes:
    rng = np.random.default_rng(seed)
    buffer = io.BytesIO()
    Image.fromarray(rng.integers(0, 255, size=(size[1], size[0], 3), dtype=np.uint8)).save(buffer, format="PNG")
    return buffer.getvalue()


def labelme(object_box, subject_box=None, size=(96, 64)) -> bytes:
    shapes = [{"label": "object", "points": [list(object_box[:2]), list(object_box[2:])], "shape_type": "rectangle"}]
    if subject_box is not None:
        shapes.append({"label": "subject", "points": [list(subject_box[:2]), list(subject_box[2:])], "shape_type": "rectangle"})
    return json.dumps({"shapes": shapes, "imageWidth": size[0], "imageHeight": size[1]}).encode()


def uploaded_state(context, name: str = "my photo.png") -> ExplorerState:
    """A state on an uploaded photo and the Chair test cloud (a PIAD point file: it has labels)."""
    state = _state_on(context)
    state.set_image(read_image_upload(png(), name))
    return state


# ------------------------------------------------------------------ an upload's affordance


def test_an_uploads_affordance_is_unknown_until_named_and_never_the_prediction(context):
    state = uploaded_state(context)
    result = state.ground()
    assert state.photo_affordance is None and not state.photo_affordance_named
    # No ground truth is made up from the model's own top-1, so no pair metrics.
    assert state.gt_affordance() is None and state.ground_truth() is None and state.metrics() is None
    assert metrics_text(state) == NEEDS_AFFORDANCE and "unknown" in NEEDS_AFFORDANCE
    # Named: the cloud's ground truth of that affordance and the pair's metrics, as the protocol computes them.
    state.set_photo_affordance("sit")
    truth = state.cloud.labels[:, AFFORDANCE_INDEX["sit"]]
    np.testing.assert_array_equal(state.ground_truth(), truth)
    expected = per_sample_metrics(result.grounding.heatmap, truth)
    assert state.metrics() == pytest.approx({name: float(values[0]) for name, values in expected.items()}, nan_ok=True)
    assert metrics_text(state).startswith("Against **sit**")
    version = state.version
    state.set_photo_affordance(UNKNOWN_AFFORDANCE)  # back to unknown; never a re-grounding
    assert state.photo_affordance is None and state.metrics() is None and state.version == version
    with pytest.raises(InputError, match="'fly'"):
        state.set_photo_affordance("fly")
    # A new photo forgets the name given to the last one.
    state.set_photo_affordance("lay")
    state.set_image(read_image_upload(png(seed=1), "other.png"))
    assert state.photo_affordance is None


def test_dataset_images_and_piad_named_uploads_keep_the_affordance_of_their_file_name(context):
    state = _state_on(context)
    assert state.photo_affordance == "sit" and state.photo_affordance_named
    with pytest.raises(InputError, match="by its file name"):
        state.set_photo_affordance("lay")
    upload = read_image_upload(png(), "Img_Test_Bag_lift_7.png")
    assert (upload.affordance, upload.object_class) == ("lift", "Bag")
    state.set_image(upload)
    assert state.photo_affordance == "lift" and state.gt_affordance() == "lift"
    assert "comes from its file name" in image_loaded_text(upload)
    assert "unknown" in image_loaded_text(read_image_upload(png(), "holiday.png"))
    # A column chosen on the Ground truth panel still wins over the photo's.
    state.set_gt_column("grasp")
    assert state.gt_affordance() == "grasp"
    state.set_gt_column(IMAGE_AFFORDANCE)


# ------------------------------------------------------------------ boxes


def test_an_upload_starts_with_both_boxes_on_the_whole_photo_and_says_so(context):
    state = uploaded_state(context)
    whole = (0.0, 0.0, 96.0, 64.0)
    assert state.boxes == {"subject": whole, "object": whole}
    assert "whole photo" in boxes_note(state)
    assert "person or hand acting" in BOXES_EXPLAINED and "thing acted on" in BOXES_EXPLAINED
    assert boxes_note(_state_on(context)) == "Starting boxes: the dataset's."


def test_labelme_boxes_uploaded_for_a_photo_are_read_checked_and_reset_to(context):
    state = uploaded_state(context)
    boxes = read_boxes_upload(labelme((10, 5, 60, 50), (0, 0, 30, 64)), "photo.json", state.image.size)
    state.use_boxes(boxes)
    assert state.boxes == {"subject": (0.0, 0.0, 30.0, 64.0), "object": (10.0, 5.0, 60.0, 50.0)}
    assert boxes_note(state) == "Starting boxes: the uploaded box file's."
    state.set_box("object", (1, 1, 20, 20))
    assert state.reset_boxes() and state.boxes["object"] == (10.0, 5.0, 60.0, 50.0)  # back to the file's boxes
    # Boxes drawn on a resized copy are scaled as the dataset's are; others are refused with the file's name.
    scaled = read_boxes_upload(labelme((20, 10, 120, 100), size=(192, 128)), "big.json", (96, 64))
    assert scaled.object == pytest.approx((10.0, 5.0, 60.0, 50.0))
    with pytest.raises(IagErrorTypes, match="wide.json"):
        read_boxes_upload(labelme((1, 1, 5, 5), size=(300, 64)), "wide.json", (96, 64))
    with pytest.raises(FileFormatError, match="notes.json"):
        read_boxes_upload(b"not json at all", "notes.json", (96, 64))
    with pytest.raises(InputError, match="boxes.txt"):
        read_boxes_upload(labelme((1, 1, 5, 5)), "boxes.txt", (96, 64))
    with pytest.raises(InputError, match="more than the 20 MB"):
        read_boxes_upload(b" " * (MAX_UPLOAD_BYTES + 1), "huge.json", (96, 64))
    with pytest.raises(InputError, match="empty"):
        read_boxes_upload(b"", "empty.json", (96, 64))


from iag.errors import IagError as IagErrorTypes  # noqa: E402 (the family the box checks raise)


def test_reset_can_be_undone_until_the_next_edit(context):
    state = _state_on(context)
    own = dict(state.boxes)
    state.set_box("object", (5, 5, 40, 40))
    edited = dict(state.boxes)
    assert state.reset_boxes() and state.boxes == own and state.can_undo_reset
    assert state.undo_reset() and state.boxes == edited and not state.can_undo_reset
    assert not state.undo_reset()
    assert state.reset_boxes()
    state.set_box("subject", (1, 1, 9, 9))  # an edit after the reset: nothing to undo any more
    assert not state.can_undo_reset
    assert state.reset_boxes() and not state.reset_boxes()  # resetting what is already the image's boxes: no change


def test_while_drawing_the_view_says_which_box_the_drag_draws():
    assert drawing_label("subject") == "drag to draw the SUBJECT box (yellow)"
    assert drawing_label("object") == "drag to draw the OBJECT box (red)"
    assert drawing_label("off") == "interaction image"


# ------------------------------------------------------------------ plain words


def test_the_answer_comes_first_with_the_share_of_points_at_the_threshold(context):
    state = _state_on(context)
    result = state.ground()
    heatmap = result.grounding.heatmap
    for threshold in (0.3, 0.5, 0.9):
        state.threshold = threshold
        counted = sum(1 for value in heatmap.tolist() if value >= threshold) / len(heatmap)
        assert share_above(heatmap, threshold) == pytest.approx(counted)
        name, p = result.grounding.top[0]
        assert answer_text(state, result).startswith(f"**{name} {100 * p:.0f}%**, on {100 * counted:.0f}% of the points")


def test_every_term_has_a_short_hover_text():
    for name in ("gate", "phi", "sa3 centre", "AUC", "aIOU", "SIM", "MAE", "threshold"):
        assert 20 < len(TERMS[name]) < 220, name
        marked = term(name)
        assert marked.startswith('<abbr title="') and marked.endswith(f">{name}</abbr>")
    assert term("AUC", 'a <b>"x"') == f'<abbr title="{TERMS["AUC"]}">a &lt;b&gt;&quot;x&quot;</abbr>'


# ------------------------------------------------------------------ the photo hidden


def test_the_photo_hidden_line_grounds_a_grey_picture_with_the_same_boxes(context):
    state = uploaded_state(context)
    state.set_photo_affordance("sit")
    result = state.ground()
    assert photo_decides_text(state).endswith("*grounding the photo hidden ...*")
    hidden = state.ground_without_photo()
    assert state.without_photo_is_current
    # Independently: the same boxes on a flat grey picture of the photo's size, grounded on the same encoding.
    grounder = context.grounder(state.model)
    grey = Image.new("RGB", state.image.size, (128, 128, 128))
    from iag.data.io import BoxPair

    by_hand = grounder.ground(
        grounder.prepare_image(grey, BoxPair(object=state.boxes["object"], subject=state.boxes["subject"])), state.prepared
    )
    np.testing.assert_allclose(hidden.grounding.heatmap, by_hand.heatmap, atol=1e-5)
    line = photo_decides_text(state)
    shown = [f"{name} {100 * p:.0f}%" for name, p in by_hand.top]
    assert f"photo hidden (grey, same boxes): {', '.join(shown)}" in line
    assert line.startswith("With the photo: " + ", ".join(f"{n} {100 * p:.0f}%" for n, p in result.grounding.top))
    decided = result.grounding.top[0][0] != by_hand.top[0][0]
    assert ("the photo decided" in line) == decided and ("the same top-1 without it" in line) == (not decided)
    state.set_box("object", (2, 2, 50, 50))
    assert not state.without_photo_is_current  # a box change: the line waits for the new grounding


def test_the_photo_hidden_grounding_waits_for_the_inputs_to_rest_and_skips_display_changes(context, monkeypatch):
    calls = []
    with headless_session(context) as session:
        state = session.state
        original = ExplorerState.ground_without_photo
        monkeypatch.setattr(ExplorerState, "ground_without_photo", lambda self: calls.append(self.version) or original(self))
        assert session.wait_idle(30)
        calls.clear()
        for step in range(5):  # a drag: five box changes in quick succession
            x1, y1, x2, y2 = state.boxes["object"]
            state.set_box("object", (x1, y1, x2 - 1 - step, y2))
            session.changed(Change.BOXES)
            time.sleep(0.02)
        assert session.wait_idle(30)
        assert calls == [state.version] and state.without_photo_is_current  # once, for the boxes the drag ended on
        calls.clear()
        for threshold in (0.2, 0.4, 0.6):  # the threshold never asks for it again
            state.threshold = threshold
            session.changed(Change.DISPLAY)
        assert session.wait_idle(30) and calls == []


# ------------------------------------------------------------------ controls that show what they do


def test_threshold_is_off_until_the_mask_is_ticked_and_object_class_says_what_it_changes(context):
    with headless_session(context) as session:
        gui = session.client.gui
        handles = {getattr(h, "label", None): h for h in gui._gui_input_handle_from_uuid.values()}  # noqa: SLF001
        threshold, mask, object_class = handles["Threshold"], handles["Binary mask"], handles["Object class"]
        assert threshold.disabled and "Binary mask" in threshold.hint
        assert "heatmap does not change" in object_class.hint
        mask.value = True
        for callback in mask._impl.update_cb:  # noqa: SLF001 (the callback a browser's tick runs)
            callback(type("Event", (), {"client": None, "target": mask})())
        assert not threshold.disabled and session.state.show_mask


def test_the_ranked_table_fits_the_sidebar():
    assert wrappable("Img_Test_Bag_lift_1") == "Img\\_\u200bTest\\_\u200bBag\\_\u200blift\\_\u200b1"
    assert short_cloud_name("Point_Test_Bag_3") == "Bag_3" and short_cloud_name("chair.ply") == "chair.ply"
    wrapped = scrolling_table("| a |\n|---|\n| 1 |")
    assert '<div style="overflow-x: auto; max-width: 100%">' in wrapped and "\n\n| a |" in wrapped


def test_a_study_with_fewer_clouds_than_asked_says_how_many_and_why():
    assert shortfall_note(3, 12, "clouds", "of class Chair") == "3 clouds, not 12: the dataset has only 3 clouds of class Chair"
    assert shortfall_note(12, 12, "clouds", "of class Chair") == ""
    assert shortfall_note(24, 99, "images", "of class Bag") == ""  # a study holds at most 24: nothing is missing


def test_bar_charts_scale_their_axis_to_the_data():
    from iag.evaluation.result_charts import group_bars

    groups = {"sit": {"AUC": 83.0, "pairs": 3}, "lay": {"AUC": 99.5, "pairs": 2}}
    figure = group_bars(groups, "AUC", title="AUC per affordance", overall=90.0)
    low, high = fit_axis_to_data(figure, [83.0, 99.5, 90.0], "AUC")
    assert figure.axes[0].get_xlim() == (low, high)
    assert 75.0 < low < 83.0 and 99.5 < high <= 100.0
    assert all(text.get_position()[0] == high for text in figure.axes[0].texts)


def test_notifications_replace_each_other(context):
    class Notice:
        def __init__(self, shown, title):
            self.shown, self.title = shown, title
            shown.append(self)

        def remove(self):
            self.shown.remove(self)

    class Client:
        client_id = 0

        def __init__(self):
            self.shown = []
            self.scene = self.gui = None

        def add_notification(self, title, body, **kwargs):
            return Notice(self.shown, title)

    session = ClientSession.__new__(ClientSession)
    session.client, session._lock, session._notice = Client(), threading.Lock(), None  # noqa: SLF001 (no scene needed)
    session.context = context
    for title in ("Image loaded", "Point cloud loaded", "Upload refused"):
        session.notify(title, "...")
    assert [notice.title for notice in session.client.shown] == ["Upload refused"]


def test_no_server_path_in_the_page(tmp_path, context):
    sources = ResultsSources({}, None, (tmp_path / "data", tmp_path / "cache"))
    with pytest.raises(InputError) as info:
        sources.readable("/etc/passwd")
    assert str(tmp_path) not in str(info.value) and "passwd" in str(info.value)
    # A message naming a file under the dataset or the home folder shows it from that folder's name on.
    root = context.catalog.root
    shown = context.page_text(f"{root}/Seen/Img/a.jpg: not a JPEG; see {Path.home()}/notes and {Path.cwd()}")
    assert shown == f"{root.name}/Seen/Img/a.jpg: not a JPEG; see {Path.home().name}/notes and {Path.cwd().name}"
    assert context.page_text("/etc/passwd: refused") == "/etc/passwd: refused"  # not a server folder of ours


# ------------------------------------------------------------------ back to my input


def test_save_and_restore_the_users_input(context):
    with headless_session(context) as session:
        state = session.state
        state.set_image(read_image_upload(png(), "mine.png"))
        state.set_box("object", (10, 10, 50, 40))
        buffer = io.BytesIO()
        np.save(buffer, np.random.default_rng(2).normal(size=(600, 3)).astype(np.float32))
        state.set_cloud(read_cloud_upload(buffer.getvalue(), "mine.npy", context.upload_key("mine.npy")))
        orientation = cloud_orientation(session)
        assert orientation.set_up("z")
        state.set_object_class("Chair")
        state.set_photo_affordance("sit")
        before = (state.image, dict(state.boxes), state.cloud.key, orientation.orientation)
        saved = save_input(session, orientation)
        # Another pair replaces all of it, as Results > Open pair does.
        item = context.catalog.image("Img_Test_Bag_lift_1")
        state.set_image(context.dataset_image(item))
        state.set_cloud(context.dataset_cloud(context.catalog.default_cloud(item)))
        assert orientation.orientation.up == "y" and state.photo_affordance == "lift"
        restore_input(session, orientation, saved)
        assert session.wait_idle(30)
        assert (state.image, state.boxes, state.cloud.key, orientation.orientation) == before
        assert state.object_class == "Chair" and state.photo_affordance == "sit" and state.is_current
        np.testing.assert_allclose(state.cloud.points[:, 1], saved.cloud.points[:, 2], atol=1e-6)  # z-up, turned y-up


# ------------------------------------------------------------------ the controls, as a tab shows them


def controls(session) -> dict[str, object]:
    """This tab's GUI controls by label (the first of a label)."""
    found = {}
    for handle in session.client.gui._gui_input_handle_from_uuid.values():  # noqa: SLF001 (the tab's own controls)
        found.setdefault(getattr(handle, "label", None), handle)
    return found


def press(handle) -> None:
    """Run a control's callbacks as a browser's click or edit would."""
    event = type("Event", (), {"client": object(), "target": handle})()
    for callback in handle._impl.update_cb:  # noqa: SLF001
        callback(event)


def test_a_tab_shows_an_uploads_boxes_affordance_and_drawing(context):
    with headless_session(context) as session:
        state, gui = session.state, controls(session)
        assert session.wait_idle(30)
        affordance = gui["Photo's affordance"]
        assert affordance.disabled and affordance.value == state.image.affordance  # a dataset image: its file's
        state.set_box("subject", None)
        session.changed(Change.BOXES)
        assert session.wait_idle(30)
        state.set_image(read_image_upload(png((160, 159)), "folding chair.png"))
        session.changed(Change.IMAGE, Change.BOXES, Change.PHOTO_AFFORDANCE)
        assert session.wait_idle(30)
        # The fields show the new photo's numbers (its whole size), enabled: both boxes are on.
        for which in ("subject", "object"):
            fields = [gui[f"{which} {corner}"] for corner in ("x1", "y1", "x2", "y2")]
            assert [f.value for f in fields] == [0.0, 0.0, 160.0, 159.0] and not any(f.disabled for f in fields)
        assert gui["Subject box"].value is True
        assert not affordance.disabled and affordance.value == UNKNOWN_AFFORDANCE
        affordance.value = "sit"
        press(affordance)
        assert session.wait_idle(30) and state.photo_affordance == "sit"
        # Reset, then undo it from its button.
        state.set_box("object", (10, 10, 80, 80))
        session.changed(Change.BOXES)
        assert session.wait_idle(30) and not gui["Undo reset"].visible
        press(gui["Reset to the image's boxes"])
        assert session.wait_idle(30) and state.boxes["object"] == (0.0, 0.0, 160.0, 159.0) and gui["Undo reset"].visible
        press(gui["Undo reset"])
        assert session.wait_idle(30) and state.boxes["object"] == (10.0, 10.0, 80.0, 80.0) and not gui["Undo reset"].visible
        # Unticking the subject box greys its fields but keeps this photo's numbers; ticking it brings the whole photo.
        gui["Subject box"].value = False
        press(gui["Subject box"])
        assert session.wait_idle(30) and state.boxes["subject"] is None
        assert [gui[f"subject {c}"].value for c in ("x1", "y1", "x2", "y2")] == [0.0, 0.0, 160.0, 159.0]
        assert gui["subject x1"].disabled
        # While drawing, the image plane's label says which box a drag draws.
        gui["Draw"].value = "subject"
        press(gui["Draw"])
        assert session.view.labels["image"].text == drawing_label("subject")
        gui["Draw"].value = "off"
        press(gui["Draw"])
        assert session.view.labels["image"].text == "interaction image"
