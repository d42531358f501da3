"""The fast point ops of iag.network.ops against slow loop versions (tests/reference_iag.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from iag.network import ops

import reference_iag as ref

DEVICES = [
    "cpu",
    pytest.param(
        "cuda",
        marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine"),
    ),
]


# ----------------------------------------------------------------------------
# Clouds
# ----------------------------------------------------------------------------


def random_clouds(seed: int, batch: int, n: int, dtype=np.float32) -> np.ndarray:
    """[batch, n, 3] points drawn uniformly from the cube [-1, 1]^3."""
    rng = np.random.default_rng(seed)
    return (rng.uniform(-1.0, 1.0, size=(batch, n, 3))).astype(dtype)


def grid_cloud(seed: int, side: int = 5, step: float = 0.25) -> np.ndarray:
    """[side**3, 3] float32 grid points in shuffled order: exact, many-way distance ties."""
    axis = np.arange(side, dtype=np.float32) * np.float32(step)
    pts = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    return pts[np.random.default_rng(seed).permutation(len(pts))].astype(np.float32)


def duplicated_cloud(seed: int, n_distinct: int) -> np.ndarray:
    """[2 * n_distinct, 3] float32: every point twice, in shuffled order."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-1, 1, size=(n_distinct, 3)).astype(np.float32)
    both = np.concatenate([pts, pts])
    return both[rng.permutation(len(both))]


def piad_like(seed: int, n: int) -> np.ndarray:
    return ref.random_cloud(np.random.default_rng(seed), n)


def first_mismatch(fast: np.ndarray, slow: np.ndarray) -> str:
    where = np.argwhere(fast != slow)
    if where.size == 0:
        return "none"
    i = tuple(where[0])
    return f"{len(where)} entries differ; first at {i}: fast {fast[i]} vs slow {slow[i]}"


def assert_same_indices(fast: torch.Tensor, slow: np.ndarray) -> None:
    assert fast.dtype == torch.long
    got = fast.cpu().numpy()
    assert got.shape == slow.shape
    assert np.array_equal(got, slow), first_mismatch(got, slow)


# ----------------------------------------------------------------------------
# The slow versions themselves, on cases small enough to check by hand
# ----------------------------------------------------------------------------


def test_slow_ops_on_a_hand_checked_case():
    pts = np.array([[0, 0, 0], [1, 0, 0], [3, 0, 0], [0, 2, 0], [3, 0, 0]], dtype=np.float32)
    # From 0: farthest is 2 (d2 9, tie with 4 -> lower index); then 3 (d2 4 to 0, 13 to 2).
    assert ref.farthest_point_sample_slow(pts, 4).tolist() == [0, 2, 3, 1]
    centres = pts[[0, 2]]
    assert ref.ball_query_slow(pts, centres, 1.0, 3).tolist() == [[0, 1, 0], [2, 4, 2]]
    idx, w = ref.three_nn_slow(np.array([[1, 0, 0]], dtype=np.float32), pts)
    assert idx.tolist() == [[1, 0, 2]]  # d2 0, 1, 4 (then 4: index 4 loses the tie to 2)
    recip = 1.0 / (np.array([0, 1, 4]) + 1e-8)
    np.testing.assert_allclose(w[0], recip / recip.sum(), rtol=1e-6)


# ----------------------------------------------------------------------------
# Farthest point sampling
# ----------------------------------------------------------------------------


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize(("seed", "n_points", "n"), [(0, 2048, 512), (1, 100, 100), (2, 777, 128), (3, 4096, 64)])
def test_fps_matches_slow_on_random_clouds(device, seed, n_points, n):
    clouds = np.stack([piad_like(seed * 10 + b, n_points) for b in range(2)])
    fast = ops.farthest_point_sample(torch.from_numpy(clouds).to(device), n)
    slow = np.stack([ref.farthest_point_sample_slow(c, n) for c in clouds])
    assert_same_indices(fast, slow)
    assert (slow[:, 0] == 0).all()
    for b in range(2):  # one cloud alone takes its own path on a CPU
        assert_same_indices(ops.farthest_point_sample(torch.from_numpy(clouds[b : b + 1]).to(device), n), slow[b : b + 1])


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fps_matches_slow_on_grid_ties(device, seed):
    clouds = np.stack([grid_cloud(seed), grid_cloud(seed + 100)])
    for n in (10, 64, 125):
        fast = ops.farthest_point_sample(torch.from_numpy(clouds).to(device), n)
        assert_same_indices(fast, np.stack([ref.farthest_point_sample_slow(c, n) for c in clouds]))
        one = ops.farthest_point_sample(torch.from_numpy(clouds[1:]).to(device), n)
        assert_same_indices(one, ref.farthest_point_sample_slow(clouds[1], n)[None])


@pytest.mark.parametrize("device", DEVICES)
def test_fps_on_repeated_points(device):
    cloud = duplicated_cloud(4, 150)  # 300 points, every one twice
    for n in (150, 151, 300):
        fast = ops.farthest_point_sample(torch.from_numpy(cloud[None]).to(device), n)
        slow = ref.farthest_point_sample_slow(cloud, n)
        assert_same_indices(fast, slow[None])
    # The first 150 centres are 150 distinct positions; after that only zero distances remain.
    first = cloud[slow[:150]]
    assert len(np.unique(first, axis=0)) == 150
    all_same = np.full((4, 3), 1.5, dtype=np.float32)
    fast = ops.farthest_point_sample(torch.from_numpy(all_same[None]).to(device), 4)
    assert fast.tolist() == [[0, 0, 0, 0]]


def test_fps_float64():
    clouds = random_clouds(5, 2, 777, np.float64)
    fast = ops.farthest_point_sample(torch.from_numpy(clouds), 200)
    assert_same_indices(fast, np.stack([ref.farthest_point_sample_slow(c, 200) for c in clouds]))


# ----------------------------------------------------------------------------
# Ball query
# ----------------------------------------------------------------------------


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize(("seed", "n_points", "n_centres"), [(0, 2048, 512), (1, 100, 30), (2, 777, 128), (3, 4096, 64)])
def test_ball_query_matches_slow_on_random_clouds(device, seed, n_points, n_centres):
    clouds = np.stack([piad_like(seed * 10 + b, n_points) for b in range(2)])
    centres = np.stack([c[ref.farthest_point_sample_slow(c, n_centres)] for c in clouds])
    xyz_t = torch.from_numpy(clouds).to(device)
    centres_t = torch.from_numpy(centres).to(device)
    padded = 0
    for radius, k in [(0.1, 32), (0.2, 64), (0.4, 128), (0.8, 128), (0.2, 16), (0.05, 64)]:
        fast = ops.ball_query(xyz_t, centres_t, radius, k)
        slow = np.stack([ref.ball_query_slow(p, c, radius, k) for p, c in zip(clouds, centres)])
        assert_same_indices(fast, slow)
        padded += int((slow[..., -1] == slow[..., 0]).sum())
    # Centres with fewer than K neighbours (padding) must have occurred in these cases.
    assert padded > 0


def test_ball_query_on_a_cloud_too_large_for_16_bit_counts():
    """Past 32767 points the running counts are int32; the answer is the slow version's all the same."""
    clouds = random_clouds(11, 1, 40_000)
    centres = clouds[:, ::10_000][:, :4]
    for radius, k in [(0.3, 64), (2.0, 40_000)]:  # the second: every point inside, more slots than int16 holds
        fast = ops.ball_query(torch.from_numpy(clouds), torch.from_numpy(centres), radius, k)
        assert_same_indices(fast, np.stack([ref.ball_query_slow(p, c, radius, k) for p, c in zip(clouds, centres)]))


@pytest.mark.parametrize("device", DEVICES)
def test_ball_query_radius_holding_only_the_centre(device):
    clouds = random_clouds(6, 3, 500)
    centre_idx = np.stack([ref.farthest_point_sample_slow(c, 40) for c in clouds])
    centres = np.stack([c[i] for c, i in zip(clouds, centre_idx)])
    for radius in (0.0, 1e-4):
        fast = ops.ball_query(torch.from_numpy(clouds).to(device), torch.from_numpy(centres).to(device), radius, 8)
        slow = np.stack([ref.ball_query_slow(p, c, radius, 8) for p, c in zip(clouds, centres)])
        assert_same_indices(fast, slow)
        # Independent of the slow version: every slot is the centre's own index.
        assert np.array_equal(fast.cpu().numpy(), np.repeat(centre_idx[..., None], 8, axis=-1))


@pytest.mark.parametrize("device", DEVICES)
def test_ball_query_on_repeated_points_and_grid_boundaries(device):
    dup = duplicated_cloud(7, 200)
    dup_centres = dup[ref.farthest_point_sample_slow(dup, 50)]
    grid = grid_cloud(8, side=6)[:200]
    grid_centres = grid[ref.farthest_point_sample_slow(grid, 50)]
    cases = [
        (dup, dup_centres, 0.0, 4),  # radius 0 holds the point and its twin
        (dup, dup_centres, 0.3, 16),
        # Grid spacing 0.25: radius 0.25 and 0.5 put neighbours exactly on the boundary (<=).
        (grid, grid_centres, 0.25, 8),
        (grid, grid_centres, 0.5, 40),
        (grid, grid_centres, 0.25 * np.sqrt(2.0), 20),
    ]
    for pts, centres, radius, k in cases:
        fast = ops.ball_query(
            torch.from_numpy(pts[None]).to(device), torch.from_numpy(centres[None]).to(device), float(radius), k
        )
        assert_same_indices(fast, ref.ball_query_slow(pts, centres, float(radius), k)[None])
    # On the grid with radius 0.25 a centre has itself and up to 6 axis neighbours, no more.
    counts = [len(set(row)) for row in ref.ball_query_slow(grid, grid_centres, 0.25, 8)]
    assert max(counts) <= 7 and min(counts) >= 2


@pytest.mark.parametrize("device", DEVICES)
def test_ball_query_threshold_is_r_squared_in_the_input_dtype(device):
    # d2 of exactly float32(r*r) is inside; the next float32 above it is outside.
    # (float32(0.1) ** 2 is that next float, so r = 0.1 tells the two readings of "r*r" apart.)
    radius = 0.1
    r2 = np.float32(radius * radius)
    above = np.nextafter(r2, np.float32(1.0))
    pts = np.array([[0, 0, 0], [0.05398503, 0.08417611, 0], [0.0999663, 0.0025958633, 0]], dtype=np.float32)
    d2 = ref.squared_distances(pts, pts[0])
    assert d2[2] == r2 and d2[1] == above, "test construction: one point on each side of the boundary"
    fast = ops.ball_query(torch.from_numpy(pts[None]).to(device), torch.from_numpy(pts[None, :1]).to(device), radius, 3)
    slow = ref.ball_query_slow(pts, pts[:1], radius, 3)
    assert slow.tolist() == [[0, 2, 0]]
    assert_same_indices(fast, slow[None])


def test_ball_query_float64_and_free_centres():
    clouds = random_clouds(9, 2, 600, np.float64)
    rng = np.random.default_rng(9)
    centres = rng.uniform(-0.5, 0.5, size=(2, 50, 3))  # not points of the cloud; balls non-empty at r=0.5
    fast = ops.ball_query(torch.from_numpy(clouds), torch.from_numpy(centres), 0.5, 64)
    slow = np.stack([ref.ball_query_slow(p, c, 0.5, 64) for p, c in zip(clouds, centres)])
    assert_same_indices(fast, slow)


def test_ball_query_empty_ball_gets_index_zero_as_documented():
    # Not covered by the spec (network centres are always cloud points); iag.network.ops documents index 0.
    pts = torch.tensor([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]])
    centres = torch.tensor([[[5.0, 5.0, 5.0], [1.0, 0.0, 0.0]]])
    assert ops.ball_query(pts, centres, 0.5, 3).tolist() == [[[0, 0, 0], [1, 1, 1]]]


# ----------------------------------------------------------------------------
# 3-NN interpolation
# ----------------------------------------------------------------------------


def check_interpolation(fine: np.ndarray, coarse: np.ndarray, feats: np.ndarray, device: str) -> None:
    """fine [B,N,3], coarse [B,S,3], feats [B,C,S]: neighbours identical, values within 1e-5."""
    fast = ops.three_nn_interpolate(
        torch.from_numpy(fine).to(device), torch.from_numpy(coarse).to(device), torch.from_numpy(feats).to(device)
    )
    slow = np.stack([ref.three_nn_interpolate_slow(f, c, x) for f, c, x in zip(fine, coarse, feats)])
    assert tuple(fast.shape) == slow.shape
    assert fast.dtype == torch.from_numpy(feats).dtype
    diff = np.abs(fast.cpu().numpy() - slow).max()
    assert diff <= 1e-5, f"max abs difference {diff}"
    nn_fast = ops.three_nn(torch.from_numpy(fine).to(device), torch.from_numpy(coarse).to(device))
    for b in range(fine.shape[0]):
        idx, w = ref.three_nn_slow(fine[b], coarse[b])
        assert_same_indices(nn_fast.index[b], idx)
        np.testing.assert_allclose(nn_fast.weight[b].cpu().numpy(), w, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize(("seed", "n_fine", "n_coarse"), [(0, 2048, 512), (1, 100, 30), (2, 777, 128), (3, 4096, 64)])
def test_interpolation_matches_slow_on_random_clouds(device, seed, n_fine, n_coarse):
    fine = np.stack([piad_like(seed * 10 + b, n_fine) for b in range(2)])
    # Coarse points are FPS centres of the fine cloud, as in the network: some d2 are exactly 0.
    coarse = np.stack([f[ref.farthest_point_sample_slow(f, n_coarse)] for f in fine])
    feats = np.random.default_rng(seed).normal(size=(2, 24, n_coarse)).astype(np.float32)
    check_interpolation(fine, coarse, feats, device)


@pytest.mark.parametrize("device", DEVICES)
def test_interpolation_with_ties_and_repeated_points(device):
    rng = np.random.default_rng(11)
    # Coarse grid points: a fine point at a cell centre is equidistant from 8 of them.
    grid = grid_cloud(11, side=4)
    cell_centres = (grid[:20] + np.float32(0.125)).astype(np.float32)
    fine = np.concatenate([cell_centres, grid[:10]])  # and some exactly on coarse points
    feats = rng.normal(size=(1, 5, len(grid))).astype(np.float32)
    check_interpolation(fine[None], grid[None], feats, device)
    # Coarse cloud with every point twice (same position, different features).
    dup = duplicated_cloud(12, 40)
    fine = rng.uniform(-1, 1, size=(1, 300, 3)).astype(np.float32)
    feats = rng.normal(size=(1, 7, len(dup))).astype(np.float32)
    check_interpolation(np.concatenate([fine, dup[None]], axis=1), dup[None], feats, device)


def test_interpolation_with_fewer_than_three_coarse_points():
    rng = np.random.default_rng(13)
    fine = rng.uniform(-1, 1, size=(2, 50, 3)).astype(np.float32)
    for s in (1, 2):
        coarse = rng.uniform(-1, 1, size=(2, s, 3)).astype(np.float32)
        feats = rng.normal(size=(2, 4, s)).astype(np.float32)
        check_interpolation(fine, coarse, feats, "cpu")


def test_interpolation_float64():
    rng = np.random.default_rng(14)
    fine = rng.uniform(-1, 1, size=(2, 333, 3))
    coarse = rng.uniform(-1, 1, size=(2, 77, 3))
    feats = rng.normal(size=(2, 6, 77))
    check_interpolation(fine, coarse, feats, "cpu")


def test_three_nn_float64_orders_by_the_float64_distance():
    # Two coarse points whose float64 squared distances differ by less than float32 can
    # resolve: the nearer one (index 3) must win over the lower index (0).
    fine = np.zeros((1, 1, 3))
    coarse = np.array([[[1.0 + 1e-12, 0, 0], [0.1, 0, 0], [0, 0.2, 0], [1.0, 0, 0]]])
    idx, _ = ref.three_nn_slow(fine[0], coarse[0])
    assert idx.tolist() == [[1, 2, 3]]
    nn_fast = ops.three_nn(torch.from_numpy(fine), torch.from_numpy(coarse))
    assert nn_fast.index.tolist() == [[[1, 2, 3]]]


# ----------------------------------------------------------------------------
# gather_points
# ----------------------------------------------------------------------------


def test_gather_points_matches_reference_gather():
    rng = np.random.default_rng(15)
    values = torch.from_numpy(rng.normal(size=(3, 50, 4)).astype(np.float32))
    index = torch.from_numpy(rng.integers(0, 50, size=(3, 7, 5)))
    assert torch.equal(ops.gather_points(values, index), ref.gather(values, index))


# ----------------------------------------------------------------------------
# Input checks
# ----------------------------------------------------------------------------

GOOD = torch.zeros(2, 10, 3)
GOOD[:, :, 0] = torch.arange(10.0)


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda: ops.farthest_point_sample(torch.zeros(10, 3), 2), "xyz"),
        (lambda: ops.farthest_point_sample(torch.zeros(2, 10, 2), 2), "xyz"),
        (lambda: ops.farthest_point_sample(torch.zeros(2, 10, 3, dtype=torch.long), 2), "xyz"),
        (lambda: ops.farthest_point_sample(np.zeros((2, 10, 3), np.float32), 2), "xyz"),
        (lambda: ops.farthest_point_sample(GOOD, 11), "n"),
        (lambda: ops.farthest_point_sample(GOOD, 0), "n"),
        (lambda: ops.farthest_point_sample(GOOD, 2.0), "n"),
        (lambda: ops.ball_query(GOOD, GOOD[:, :3], 0.5, 0), "k"),
        (lambda: ops.ball_query(GOOD, GOOD[:, :3], 0.5, -3), "k"),
        (lambda: ops.ball_query(GOOD, GOOD[:, :3], -0.1, 4), "radius"),
        (lambda: ops.ball_query(GOOD, GOOD[:, :3], float("nan"), 4), "radius"),
        (lambda: ops.ball_query(GOOD, GOOD[:1, :3], 0.5, 4), "centres"),
        (lambda: ops.ball_query(GOOD, torch.zeros(2, 3, 4), 0.5, 4), "centres"),
        (lambda: ops.ball_query(GOOD.int(), GOOD[:, :3], 0.5, 4), "xyz"),
        (lambda: ops.three_nn_interpolate(GOOD, GOOD[:, :4], torch.zeros(2, 5, 3)), "features"),
        (lambda: ops.three_nn_interpolate(GOOD, GOOD[:, :4], torch.zeros(2, 4)), "features"),
        (lambda: ops.three_nn_interpolate(GOOD, GOOD[:1, :4], torch.zeros(1, 5, 4)), "xyz_coarse"),
        (lambda: ops.three_nn_interpolate(GOOD[..., :2], GOOD[:, :4], torch.zeros(2, 5, 4)), "xyz_fine"),
    ],
)
def test_bad_input_raises_value_error_naming_the_argument(call, name):
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        call()


def test_fps_numpy_and_torch_loops_agree_including_ties():
    from iag.network.ops import _farthest_point_sample_numpy, _farthest_point_sample_torch

    rng = np.random.default_rng(3)
    grid = np.stack(np.meshgrid(*[np.arange(6)] * 3, indexing="ij"), -1).reshape(-1, 3).astype(np.float32)
    clouds = [rng.normal(size=(2, 777, 3)).astype(np.float32), np.repeat(grid[None], 2, 0), np.concatenate([grid, grid])[None]]
    for cloud in clouds:
        n = min(100, cloud.shape[1])
        np.testing.assert_array_equal(
            _farthest_point_sample_numpy(cloud, n), _farthest_point_sample_torch(torch.from_numpy(cloud), n).numpy()
        )


def test_weighted_rows_equals_the_explicit_weighted_sum_and_its_gradient():
    from iag.network.ops import weighted_rows

    g = torch.Generator().manual_seed(5)
    values = torch.randn(3, 7, 5, generator=g, dtype=torch.float64, requires_grad=True)
    index = torch.randint(0, 7, (3, 11, 3), generator=g)
    index[0, 0] = 2  # one row picked three times
    weight = torch.rand(3, 11, 3, generator=g, dtype=torch.float64)
    expected = torch.stack([
        torch.stack([sum(weight[b, n, j] * values[b, index[b, n, j]] for j in range(3)) for n in range(11)])
        for b in range(3)
    ])
    got = weighted_rows(values, index, weight)
    torch.testing.assert_close(got, expected, rtol=1e-12, atol=1e-12)
    grad = torch.randn(3, 11, 5, generator=g, dtype=torch.float64)
    (g_expected,) = torch.autograd.grad((expected * grad).sum(), values)
    (g_got,) = torch.autograd.grad((weighted_rows(values, index, weight) * grad).sum(), values)
    torch.testing.assert_close(g_got, g_expected, rtol=1e-12, atol=1e-12)


def test_weighted_rows_gradient_leaves_unread_rows_at_zero():
    """The gradient is a weighted-bag sum over the rows that read each value: rows nobody reads, the last
    ones included, get exactly zero; float32 agrees with the explicit sum's gradient."""
    from iag.network.ops import weighted_rows

    g = torch.Generator().manual_seed(6)
    values = torch.randn(2, 9, 4, generator=g, requires_grad=True)
    index = torch.randint(1, 6, (2, 13, 3), generator=g)  # rows 0, 6, 7, 8 never read
    weight = torch.rand(2, 13, 3, generator=g)
    grad = torch.randn(2, 13, 4, generator=g)
    (got,) = torch.autograd.grad((weighted_rows(values, index, weight) * grad).sum(), values)
    picked = torch.stack([values[b, index[b]] for b in range(2)])  # [2, 13, 3, 4]
    (expected,) = torch.autograd.grad(((picked * weight[..., None]).sum(2) * grad).sum(), values)
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-6)
    assert torch.count_nonzero(got[:, [0, 6, 7, 8]]) == 0
