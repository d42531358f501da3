"""The explorer's cloud orientation without a browser: the up axis and mouse turns re-ground, refusals change nothing."""

from __future__ import annotations

import math

import numpy as np
import pytest

import iag
from iag.errors import InputError
from iag.inference import Grounder
from iag.data.io import read_cloud_with_labels

from explorer.catalog import DatasetCatalog
from explorer.orientation import CloudOrientation, Orientation, describe, quaternion_to_matrix, source_key
from explorer.context import ExplorerContext
from explorer.state import ExplorerState
from explorer.uploads import read_cloud_upload

from test_explorer_state import build_small_checkpoint, build_tiny_tree

pytestmark = pytest.mark.usefixtures("app_threads")


def turned_by_hand(points: np.ndarray) -> np.ndarray:
    """(x, y, z) -> (x, z, -y), column by column."""
    return np.stack([points[:, 0], points[:, 2], -points[:, 1]], axis=1)


def rotation_about_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    return build_tiny_tree(tmp_path_factory.mktemp("piad"))


@pytest.fixture(scope="module")
def grounder(tmp_path_factory) -> Grounder:
    return Grounder(iag.load_model(build_small_checkpoint(tmp_path_factory.mktemp("model") / "small.pt")), device="cpu")


@pytest.fixture(scope="module")
def context(tree, grounder) -> ExplorerContext:
    return ExplorerContext({"small": grounder}, DatasetCatalog.scan(tree, "Seen"))


def chair_state(context: ExplorerContext) -> ExplorerState:
    state = ExplorerState(context)
    item = context.catalog.image("Img_Test_Chair_sit_1")
    state.set_image(context.dataset_image(item))
    state.set_cloud(context.dataset_cloud(context.catalog.default_cloud(item)))
    return state


def test_up_axis_z_re_grounds_on_the_cloud_turned_y_up(context, grounder):
    state = chair_state(context)
    source = state.cloud
    orientation = CloudOrientation(state)
    before = state.ground().grounding.heatmap
    version = state.version

    assert orientation.set_up("z") is True
    assert state.version > version  # an input changed: the session grounds again
    path = context.catalog.default_cloud(context.catalog.image("Img_Test_Chair_sit_1")).path
    # What the library's reader gives for the file with up="z", bit for bit.
    np.testing.assert_array_equal(state.cloud.points, read_cloud_with_labels(path, up="z").points)
    np.testing.assert_array_equal(state.cloud.labels, source.labels)
    assert state.cloud.name == source.name and source_key(state.cloud) == source.key
    assert state.cloud.source == "oriented"  # studies of the current cloud take it as shown, not the file
    result = state.ground()
    # The heatmap a Grounder gives on the cloud turned by hand.
    expected = grounder.ground(state.prepared_image(), grounder.prepare_cloud(turned_by_hand(source.points))).heatmap
    np.testing.assert_allclose(result.grounding.heatmap, expected, atol=1e-5)
    assert np.abs(result.grounding.heatmap - before).max() > 1e-2  # the lying chair grounds differently
    assert orientation.orientation == Orientation(up="z")

    version = state.version
    assert orientation.set_up("z") is False and state.version == version  # no change, no grounding
    assert orientation.set_up("y") is True
    assert state.cloud is source  # back to the cloud as read, its encoding from the cache
    np.testing.assert_allclose(state.ground().grounding.heatmap, before, atol=1e-6)


def test_a_turn_re_grounds_and_the_shown_cloud_turns_with_it(context, grounder):
    state = chair_state(context)
    source = state.cloud
    orientation = CloudOrientation(state)
    shown_before = state.prepared.normalised.copy()
    rotation = rotation_about_y(0.7)

    assert orientation.turn(rotation) is True
    np.testing.assert_allclose(state.cloud.points, source.points.astype(np.float64) @ rotation.T, atol=1e-5)
    # The display (normalised network points) is the old one turned: no jump on release.
    np.testing.assert_allclose(state.prepared.normalised, shown_before @ rotation.T, atol=1e-5)
    result = state.ground()
    expected = grounder.ground(state.prepared_image(), grounder.prepare_cloud(source.points @ rotation.T.astype(np.float32)))
    np.testing.assert_allclose(result.grounding.heatmap, expected.heatmap, atol=1e-4)
    assert "turned 40° about (0.00, 1.00, 0.00)" in describe(orientation.orientation)

    # A quaternion (viser's w, x, y, z) of the opposite turn brings the cloud back as read.
    half = -0.35
    assert orientation.turn_quaternion((math.cos(half), 0.0, math.sin(half), 0.0)) is True
    assert state.cloud is source and orientation.orientation.is_default

    # The up axis comes first, the turn after it, in the y-up frame.
    orientation.set_up("z")
    orientation.turn(rotation)
    np.testing.assert_allclose(state.cloud.points, turned_by_hand(source.points) @ rotation.T, atol=1e-5)
    assert orientation.reset() is True
    assert state.cloud is source and orientation.orientation == Orientation()
    assert orientation.reset() is False


def test_quaternions_match_the_textbook_rotation():
    angle = 1.1
    np.testing.assert_allclose(quaternion_to_matrix((math.cos(angle / 2), 0, math.sin(angle / 2), 0)),
                               rotation_about_y(angle), atol=1e-12)
    np.testing.assert_allclose(quaternion_to_matrix((2.0, 0.0, 0.0, 0.0)), np.eye(3), atol=1e-12)  # normalised first
    for bad in ((0.0, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 1.0), (1.0, 2.0)):
        with pytest.raises(InputError, match="quaternion"):
            quaternion_to_matrix(bad)


def test_a_turn_to_non_finite_points_is_refused_and_nothing_is_lost(context):
    state = chair_state(context)
    huge = "\n".join(["0 3e38 3e38", "1 0 0", "0 1 0", "0 0 1", "0.5 0.5 0"]) + "\n"
    cloud = read_cloud_upload(huge.encode(), "far away.xyz", context.upload_key("far away.xyz"))
    state.set_cloud(cloud)  # the cloud itself is finite and grounds
    orientation = CloudOrientation(state)
    state.ground()
    version, result = state.version, state.result
    eighth = quaternion_to_matrix((math.cos(math.pi / 8), math.sin(math.pi / 8), 0.0, 0.0))  # 45 degrees about x
    with pytest.raises(InputError, match="far away.xyz turned: turning point 0 .* not a finite float32 point"):
        orientation.turn(eighth)
    assert state.cloud is cloud and state.version == version and state.result is result
    assert orientation.orientation.is_default
    np.testing.assert_array_equal(cloud.points[0], np.float32([0, 3e38, 3e38]))  # the source was not touched
    # A quarter turn keeps it in range and is accepted.
    assert orientation.set_up("z") is True
    np.testing.assert_array_equal(state.cloud.points[0], np.float32([0, 3e38, -3e38]))
    # A turn that fails after an accepted one keeps the accepted one.
    with pytest.raises(InputError, match="not a finite float32 point"):
        orientation.turn(eighth)
    assert orientation.orientation == Orientation(up="z")
    with pytest.raises(InputError, match="quaternion"):
        orientation.turn_quaternion((math.nan, 0.0, 0.0, 0.0))
    with pytest.raises(InputError, match="not a rotation"):
        orientation.turn(np.diag([1.0, 1.0, -1.0]))  # a mirror


def test_a_failed_encoding_keeps_the_previous_cloud(context, monkeypatch):
    state = chair_state(context)
    source = state.cloud
    orientation = CloudOrientation(state)

    def broken(cloud, model):
        raise InputError("points: the encoder broke")

    monkeypatch.setattr(context, "prepared_cloud", broken)
    with pytest.raises(InputError, match="the encoder broke"):
        orientation.set_up("z")
    assert state.cloud is source and orientation.orientation.is_default


def test_a_cloud_set_elsewhere_starts_upright(context):
    state = chair_state(context)
    orientation = CloudOrientation(state)
    orientation.set_up("z")
    bag = context.dataset_cloud(context.catalog.default_cloud(context.catalog.image("Img_Test_Bag_lift_1")))
    state.set_cloud(bag)  # a dataset pick or an upload
    assert orientation.orientation == Orientation() and orientation.source is bag
    orientation.set_up("z")
    np.testing.assert_array_equal(state.cloud.points, turned_by_hand(bag.points))
    state.set_model("small")  # re-encodes the same (oriented) cloud: the orientation stays
    assert orientation.orientation.up == "z"


def test_bad_values_and_no_cloud(context):
    state = chair_state(context)
    orientation = CloudOrientation(state)
    version = state.version
    for bad in ("x", "Z", None):
        with pytest.raises(InputError, match="up axis: .* expected one of 'y', 'z'"):
            orientation.set_up(bad)
    assert state.version == version and orientation.orientation.is_default
    empty = CloudOrientation(ExplorerState(context))
    with pytest.raises(InputError, match="no point cloud yet"):
        empty.set_up("z")
