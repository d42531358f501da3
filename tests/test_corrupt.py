"""Robustness corruptions: geometry, amounts, label indices, determinism, parsing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from iag.data.corrupt import DEFAULT_LEVELS, corrupt, corruption_rng, parse_corruption, random_rotation
from iag.errors import InputError


def cloud(n=2048, seed=0):
    rng = np.random.default_rng(seed)
    return rng.standard_normal((n, 3)) * [1.0, 0.5, 0.2] + [0.3, -0.1, 2.0]


def rotation_angle(matrix):
    return math.acos(np.clip((np.trace(matrix) - 1) / 2, -1, 1))


def test_rotation_is_proper_orthonormal():
    rng = np.random.default_rng(1)
    for level in (1.0, 0.3, 1e-4, 0.0):
        r = random_rotation(rng, level)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
        assert rotation_angle(r) <= level * math.pi + 1e-9


def test_rotate_preserves_norms_and_order():
    points = cloud()
    out, index = corrupt(points, "rotate_so3", 1.0, np.random.default_rng(2))
    np.testing.assert_array_equal(index, np.arange(len(points)))
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), np.linalg.norm(points, axis=1), rtol=1e-12)
    # Pairwise distances too: a rigid motion, not a reflection of single points.
    np.testing.assert_allclose(np.linalg.norm(out[1:] - out[:-1], axis=1), np.linalg.norm(points[1:] - points[:-1], axis=1), rtol=1e-10)


def test_full_rotation_is_uniform():
    rng = np.random.default_rng(3)
    mats = np.stack([random_rotation(rng, 1.0) for _ in range(4000)])
    # Uniform on SO(3): E[R] = 0, R e_z uniform on the sphere (z uniform in [-1, 1]),
    # angle CDF (a - sin a) / pi.
    assert np.abs(mats.mean(0)).max() < 0.05
    z = mats[:, 2, 2]
    assert np.abs(np.quantile(z, [0.25, 0.5, 0.75]) - [-0.5, 0.0, 0.5]).max() < 0.05
    angles = np.sort([rotation_angle(m) for m in mats])
    cdf = (angles - np.sin(angles)) / math.pi
    empirical = np.arange(1, len(angles) + 1) / len(angles)
    assert np.abs(cdf - empirical).max() < 0.03  # Kolmogorov-Smirnov, p ~ 0.05 is 0.0215


def test_partial_removes_level_fraction_on_one_side():
    points = cloud()
    for level in (0.1, 0.3, 0.5, 0.9):
        out, index = corrupt(points, "partial", level, np.random.default_rng(4))
        assert out.shape == points.shape
        kept = np.unique(index)
        assert len(kept) == len(points) - round(level * len(points))
        np.testing.assert_array_equal(out, points[index])
        removed = np.setdiff1d(np.arange(len(points)), kept)
        # A plane separates kept from removed points; its normal is the
        # generator's first draw (the documented order of draws).
        rng = np.random.default_rng(4)
        v = rng.standard_normal(3)
        normal = v / np.linalg.norm(v)
        depth = points @ normal
        assert depth[kept].max() <= depth[removed].min()


def test_refill_uses_kept_points_evenly_and_first_block_is_kept_in_order():
    points = cloud(1000)
    _, index = corrupt(points, "dropout", 0.7, 5)
    kept = np.unique(index)
    assert len(kept) == 300
    np.testing.assert_array_equal(index[:300], kept)
    counts = np.bincount(index, minlength=1000)[kept]
    assert counts.min() >= 3 and counts.max() <= 4


def test_labels_follow_points():
    points = cloud(500)
    labels = np.arange(500) * 0.001  # a label that identifies each point
    for kind in ("partial", "dropout", "rotate_so3", "jitter_relative"):
        out, index = corrupt(points, kind, None, 6)
        source = points[np.round(labels[index] * 1000).astype(int)]
        if kind in ("partial", "dropout"):
            np.testing.assert_array_equal(out, source)
        elif kind == "rotate_so3":
            np.testing.assert_allclose(np.linalg.norm(out, axis=1), np.linalg.norm(source, axis=1), rtol=1e-12)
        else:
            assert np.abs(out - source).max() < 0.2


def test_jitter_scale_and_clip():
    points = cloud()
    scale = np.max(np.linalg.norm(points - points.mean(0), axis=1))
    out, index = corrupt(points, "jitter_relative", 0.02, 7)
    noise = out - points
    assert noise.std() == pytest.approx(0.02 * scale, rel=0.05)
    assert np.abs(noise).max() <= 5 * 0.02 * scale + 1e-12
    np.testing.assert_array_equal(index, np.arange(len(points)))
    # Scale-free: the same corruption of a scaled cloud is the scaled result.
    scaled, _ = corrupt(points * 3.0, "jitter_relative", 0.02, 7)
    np.testing.assert_allclose(scaled, out * 3.0, rtol=1e-10)


@pytest.mark.parametrize("kind", ["rotate_so3", "partial", "jitter_relative", "dropout"])
def test_deterministic_per_seed(kind):
    points = cloud(256)
    a = corrupt(points, kind, None, np.random.default_rng(9))
    b = corrupt(points, kind, None, np.random.default_rng(9))
    c = corrupt(points, kind, None, np.random.default_rng(10))
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.index, b.index)
    assert not np.array_equal(a.points, c.points)
    s1 = corrupt(points, kind, None, corruption_rng(0, 5))
    s2 = corrupt(points, kind, None, corruption_rng(0, 5))
    np.testing.assert_array_equal(s1.points, s2.points)


def test_zero_levels_are_identity():
    points = cloud(128)
    for kind in ("rotate_so3", "partial", "jitter_relative", "dropout"):
        out, index = corrupt(points, kind, 0.0, 1)
        np.testing.assert_allclose(out, points, atol=1e-12)
        np.testing.assert_array_equal(index, np.arange(128))


@pytest.mark.parametrize(
    "text, expected",
    [
        ("partial:0.3", ("partial", 0.3)),
        ("rotate_so3", ("rotate_so3", DEFAULT_LEVELS["rotate_so3"])),
        ("Jitter_Relative:0.05", ("jitter_relative", 0.05)),
        (" dropout : 0.5 ", ("dropout", 0.5)),
        ("rotate_so3:0.25", ("rotate_so3", 0.25)),
    ],
)
def test_parse(text, expected):
    assert parse_corruption(text) == expected


@pytest.mark.parametrize(
    "text, match",
    [
        ("blur:0.1", "unknown kind 'blur'"),
        ("", "unknown kind"),
        ("partial:", "empty level"),
        ("partial:abc", "not a number"),
        ("partial:1.0", r"partial expects a level in \[0, 1\)"),
        ("rotate_so3:1.5", r"rotate_so3 expects a level in \[0, 1\]"),
        ("jitter_relative:-0.1", "out of range"),
        ("dropout:nan", "out of range"),
    ],
)
def test_parse_bad(text, match):
    with pytest.raises(InputError, match=match):
        parse_corruption(text)


def test_corrupt_bad_input():
    with pytest.raises(InputError, match=r"\[N, 3\]"):
        corrupt(np.zeros((10, 2)), "rotate_so3")
    with pytest.raises(InputError, match="unknown kind"):
        corrupt(np.zeros((10, 3)), "twist")
    with pytest.raises(InputError, match="out of range"):
        corrupt(np.zeros((10, 3)), "dropout", 1.0)
