"""The training-mode grouped MLP (iag.network.grouped_mlp) against plain autograd of the same layers."""

from __future__ import annotations

import copy
import weakref

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from iag.network import grouped_mlp
from iag.network.grouped_mlp import grouped_mlp_max


def _layers(first: int, widths: tuple[int, ...], dtype: torch.dtype, seed: int = 0, lowest_gamma: float = -1.0):
    torch.manual_seed(seed)
    convs, bns = nn.ModuleList(), nn.ModuleList([nn.BatchNorm2d(first)])
    last = first
    for width in widths:
        convs.append(nn.Conv2d(last, width, 1))
        bns.append(nn.BatchNorm2d(width))
        last = width
    for bn in bns:  # some negative scales (by default): the max must still be the BatchNorm output's
        bn.weight.data.uniform_(lowest_gamma, 2.0)
        bn.bias.data.normal_()
        bn.running_mean.normal_()
    return convs.to(dtype), bns.to(dtype)


def _plain(per_point, per_centre, group, convs, bns):
    """The layers as autograd sees them: gather, then Conv -> BN (batch statistics) -> ReLU, max over K."""
    batch, num, channels = per_point.shape
    rows = (group + torch.arange(batch)[:, None, None] * num).reshape(-1)
    x = per_point.reshape(-1, channels)[rows].view(*group.shape, channels) - per_centre[:, :, None, :]

    def norm(t, bn):
        flat = t.reshape(-1, t.shape[-1])
        return F.batch_norm(flat, bn.running_mean, bn.running_var, bn.weight, bn.bias, True, bn.momentum, bn.eps).view(t.shape)

    x = F.relu(norm(x, bns[0]))
    for conv, bn in zip(convs, bns[1:]):
        x = F.relu(norm(x @ conv.weight.flatten(1).t() + conv.bias, bn))
    return x.amax(dim=2)


def _run(fn, inputs, convs, bns, grad_out):
    per_point, per_centre, group = (t.clone().requires_grad_(t.is_floating_point()) if t.is_floating_point() else t for t in inputs)
    out = fn(per_point, per_centre, group, convs, bns)
    (out * grad_out).sum().backward()
    grads = [per_point.grad, per_centre.grad] + [p.grad for p in [*convs.parameters(), *bns.parameters()]]
    return out, grads


def _node(out):
    """The autograd node of the function that made ``out`` (through the view of its result)."""
    node = out.grad_fn
    while node is not None and not hasattr(node, "kept"):
        node = node.next_functions[0][0] if node.next_functions else None
    return node


def _split_biases(grads, convs):
    """(conv-bias gradients, the rest): a BatchNorm with batch statistics cancels the biases before it."""
    count = len(list(convs.parameters()))
    conv_grads = grads[2 : 2 + count]
    biases = conv_grads[1::2]
    return biases, grads[:2] + conv_grads[0::2] + grads[2 + count :]


# The last layer's backward regrouped (through z^T z and the values at the max) or made from its input gradient.
@pytest.mark.parametrize("regrouped", [True, False])
# Every BatchNorm scale positive (ReLU(BN) as an add-and-ReLU, the scale moved into the weights), or some not.
@pytest.mark.parametrize("lowest_gamma", [-1.0, 0.5])
@pytest.mark.parametrize("block_rows", [1 << 15, 48])  # one block; blocks of 3 centres, the last one short
# (70, 5): a hidden layer computed 80 wide (_padded_width)
@pytest.mark.parametrize("widths", [(12, 10), (6,), (), (9, 7, 5), (70, 5)])
def test_values_gradients_and_running_statistics_equal_plain_autograd(widths, block_rows, lowest_gamma, regrouped,
                                                                      monkeypatch):
    monkeypatch.setattr(grouped_mlp, "_block_rows", lambda widest: block_rows)
    monkeypatch.setattr(grouped_mlp, "_regroup_last", lambda c_in, c_out, k: regrouped)
    dtype = torch.float64
    convs, bns = _layers(8, widths, dtype, lowest_gamma=lowest_gamma)
    g = torch.Generator().manual_seed(1)
    batch, num, centres, k = 2, 300, 40, 16
    group = torch.randint(0, num, (batch, centres, k), generator=g)
    group[:, :, k // 2 :] = group[:, :, :1]  # repeated neighbours, as ball query pads a sparse ball
    inputs = (torch.randn(batch, num, 8, generator=g, dtype=dtype), torch.randn(batch, centres, 8, generator=g, dtype=dtype), group)
    grad_out = torch.randn(batch, centres, (widths or (8,))[-1], generator=g, dtype=dtype)
    convs_b, bns_b = copy.deepcopy(convs), copy.deepcopy(bns)
    expected, expected_grads = _run(_plain, inputs, convs, bns, grad_out)
    got, got_grads = _run(grouped_mlp_max, inputs, convs_b, bns_b, grad_out)
    torch.testing.assert_close(got, expected, rtol=1e-12, atol=1e-12)
    (e_bias, expected_grads), (o_bias, got_grads) = _split_biases(expected_grads, convs), _split_biases(got_grads, convs_b)
    floor = 1e-3 * max(e.abs().max().item() for e in expected_grads)
    for e, o in zip(expected_grads, got_grads):
        assert (o - e).abs().max() <= 1e-10 * max(e.abs().max().item(), floor)
    for e, o in zip(e_bias, o_bias):  # exactly zero; autograd's is rounding noise
        assert torch.count_nonzero(o) == 0 and e.abs().max() <= 1e-10 * floor
    for bn_e, bn_o in zip(bns, bns_b):
        torch.testing.assert_close(bn_o.running_mean, bn_e.running_mean, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(bn_o.running_var, bn_e.running_var, rtol=1e-12, atol=1e-12)
        assert int(bn_o.num_batches_tracked) == 1


@pytest.mark.parametrize("lowest_gamma", [-1.0, 0.5])
def test_float32_gradients_agree_to_rounding(lowest_gamma):
    convs, bns = _layers(16, (24, 32), torch.float32, seed=3, lowest_gamma=lowest_gamma)
    g = torch.Generator().manual_seed(4)
    group = torch.randint(0, 500, (3, 64, 32), generator=g)
    inputs = (torch.randn(3, 500, 16, generator=g), torch.randn(3, 64, 16, generator=g), group)
    grad_out = torch.randn(3, 64, 32, generator=g)
    _, expected = _run(_plain, inputs, copy.deepcopy(convs), copy.deepcopy(bns), grad_out)
    _, got = _run(grouped_mlp_max, inputs, convs, bns, grad_out)
    expected, got = _split_biases(expected, convs)[1], _split_biases(got, convs)[1]
    floor = 1e-3 * max(e.abs().max().item() for e in expected)
    for e, o in zip(expected, got):
        assert (o - e).abs().max() <= 1e-4 * max(e.abs().max().item(), floor)


def test_the_published_shapes_regrouped_are_those_measured_faster():
    """The cost rule picks sa1's second and third scales and sa2's two, not sa1's first nor sa3's
    (docs/benchmarks.md: the backward passes of each in turn)."""
    published = {(32, 64, 32): False, (64, 128, 64): True, (96, 128, 128): True, (128, 256, 64): True,
                 (208, 256, 128): True, (128, 256, 16): False, (208, 256, 32): False}
    assert {shape: grouped_mlp._regroup_last(*shape) for shape in published} == published


def test_centred_gram_of_blocks_equals_the_whole_centred_product():
    """The last layer's weight gradient reads z's second moment about its mean, built a block at a time: exact in
    float64, and in float32 a large mean costs it nothing (the product of z with itself, uncentred, loses it)."""
    g = torch.Generator().manual_seed(9)
    z = torch.rand(3000, 7, generator=g, dtype=torch.float64) + 40.0  # a mean far larger than the spread
    exact = (z - z.mean(0)).t() @ (z - z.mean(0))
    for dtype, tolerance in ((torch.float64, 1e-11), (torch.float32, 1e-5)):
        gram = grouped_mlp._CentredGram()
        data = z.to(dtype)
        for start in range(0, 3000, 512):  # blocks of 512 rows, the last one short
            block = data[start : start + 512]
            gram.add(block, torch.empty_like(block))
        centred, total = gram.finish()
        assert (centred - exact).abs().max() <= tolerance * exact.abs().max()
        torch.testing.assert_close(total, z.sum(0), rtol=1e-6 if dtype == torch.float32 else 1e-12, atol=0)
    uncentred = z.float().t() @ z.float() - 3000 * torch.outer(z.float().mean(0), z.float().mean(0))
    assert (uncentred.double() - exact).abs().max() > 1e-3 * exact.abs().max()


def test_regrouped_last_layer_keeps_float32_accuracy_with_a_large_mean(monkeypatch):
    """A BatchNorm shift of 30 below the last layer (its input z about 30 +- 1): regrouped, the weight gradients in
    float32 stay within 1e-5 of float64's. (Made from the last layer's input gradient slope x + offset, row by row,
    the last layer's weight gradient is 5.7e-5 off here: the offset cancels most of slope x.)"""
    monkeypatch.setattr(grouped_mlp, "_regroup_last", lambda c_in, c_out, k: True)
    convs, bns = _layers(8, (12, 16), torch.float64, seed=11, lowest_gamma=0.5)
    bns[1].bias.data.fill_(30.0)
    g = torch.Generator().manual_seed(12)
    group = torch.randint(0, 400, (2, 50, 16), generator=g)
    inputs = (torch.randn(2, 400, 8, generator=g, dtype=torch.float64), torch.randn(2, 50, 8, generator=g, dtype=torch.float64), group)
    grad_out = torch.randn(2, 50, 16, generator=g, dtype=torch.float64)
    out64, exact = _run(grouped_mlp_max, inputs, copy.deepcopy(convs), copy.deepcopy(bns), grad_out)
    inputs32 = tuple(t.float() if t.is_floating_point() else t for t in inputs)
    out32, got = _run(grouped_mlp_max, inputs32, copy.deepcopy(convs).float(), copy.deepcopy(bns).float(), grad_out.float())
    torch.testing.assert_close(out32.double(), out64, rtol=1e-4, atol=1e-4)
    weights = [2, 4]  # the two convolutions' weights among the gradients (point, centre, then weight, bias, ...)
    for i in weights:
        assert (got[i].double() - exact[i]).abs().max() <= 1e-5 * exact[i].abs().max()


def test_keeps_far_less_for_the_backward_pass_than_plain_autograd():
    """The point of the function: the bytes saved for backward, counted by autograd's own hooks."""
    convs, bns = _layers(32, (32, 64), torch.float32)
    group = torch.randint(0, 1024, (2, 256, 64))
    per_point = torch.randn(2, 1024, 32, requires_grad=True)
    per_centre = torch.randn(2, 256, 32, requires_grad=True)

    def saved_bytes(fn) -> int:
        seen: dict[int, int] = {}

        def pack(t):
            seen[t.untyped_storage().data_ptr()] = t.untyped_storage().nbytes()
            return t

        with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
            out = fn(per_point, per_centre, group, convs, bns)
        for blocks in getattr(_node(out), "kept", ()):  # the blocks the function keeps beside its saved tensors
            for block in blocks:
                pack(block)
        return sum(seen.values())

    plain, fused = saved_bytes(_plain), saved_bytes(grouped_mlp_max)
    inputs = 2 * 256 * 64 * 32 * 4  # the input of layer 2, [B, S, K, 32] float32
    assert inputs <= fused <= 1.3 * inputs  # and the indices of the gather and the max, [B, S, K] and [B, S, 64]
    # plain: every layer's input and ReLU output (32 + 32 + 32 + 32 + 64 + 64 channels), its mask for the max;
    # fused: the input of the middle layer (32; the last layer's, 64, is made again)
    assert plain >= 6 * fused


def test_layer_count_mismatch_is_an_error():
    convs, bns = _layers(4, (5,), torch.float32)
    with pytest.raises(ValueError, match="2 BatchNorms need 1 convolutions"):
        grouped_mlp_max(torch.randn(1, 10, 4), torch.randn(1, 3, 4), torch.zeros(1, 3, 2, dtype=torch.long), [], bns)


def test_backward_lets_each_kept_block_go(monkeypatch):
    """The kept inputs live until the backward pass has read them, and no longer."""
    monkeypatch.setattr(grouped_mlp, "_block_rows", lambda widest: 64)
    convs, bns = _layers(8, (12, 16), torch.float32, seed=5)
    per_point = torch.randn(2, 200, 8, requires_grad=True)
    out = grouped_mlp_max(per_point, torch.randn(2, 30, 8), torch.randint(0, 200, (2, 30, 8)), convs, bns)
    kept = [weakref.ref(block) for blocks in _node(out).kept for block in blocks]
    assert len(kept) == 8  # the middle layer's input, 60 groups of 8 rows in blocks of 8 groups
    assert all(ref() is not None for ref in kept)
    out.sum().backward()
    assert all(ref() is None for ref in kept)


def test_backward_through_the_same_graph_twice_is_a_clear_error():
    convs, bns = _layers(4, (6, 8), torch.float32)
    per_point = torch.randn(1, 50, 4, requires_grad=True)
    out = grouped_mlp_max(per_point, torch.randn(1, 5, 4), torch.randint(0, 50, (1, 5, 6)), convs, bns)
    out.sum().backward(retain_graph=True)
    with pytest.raises(RuntimeError, match="back-propagated only once"):
        out.sum().backward()


@pytest.mark.parametrize("n, k, c", [(7, 128, 33), (5, 1, 4), (3, 13, 9)])
def test_max_over_neighbours_is_torch_max(n, k, c):
    g = torch.Generator().manual_seed(k)
    block = torch.randn(n, k, c, generator=g)
    block[:, k // 2 :] = block[:, :1]  # ties, as repeated neighbours make them
    values, where = grouped_mlp._max_over_neighbours(block)
    expected = block.amax(dim=1)
    assert torch.equal(values, expected)
    assert where.dtype == torch.long and torch.equal(block.gather(1, where[:, None]).squeeze(1), expected)


@pytest.mark.parametrize("gammas, fused", [((0.5, 2.0, 1.0), True), ((0.5, -2.0, 1.0), False), ((0.5, 0.0, 1.0), False)])
def test_relu_of_batch_norm_is_an_add_and_relu_where_every_scale_is_positive(gammas, fused):
    g = torch.Generator().manual_seed(5)
    x = torch.randn(40, 3, generator=g, dtype=torch.float64)
    mean, invstd = x.mean(0), x.var(0, unbiased=False).add(1e-5).rsqrt()
    gamma, beta = torch.tensor(gammas, dtype=torch.float64), torch.randn(3, generator=g, dtype=torch.float64)
    expected = torch.relu((x - mean) * invstd * gamma + beta)
    activation = grouped_mlp._ReluBn(mean, invstd, gamma, beta)
    z = activation(x, out=torch.empty_like(x))
    assert (activation.column_scale is not None) == fused
    torch.testing.assert_close(z * activation.column_scale if fused else z, expected, rtol=1e-12, atol=1e-12)
    assert torch.equal(z > 0, expected > 0)
    weight = torch.randn(5, 3, generator=g, dtype=torch.float64)
    torch.testing.assert_close(z @ activation.weight(weight).t(), expected @ weight.t(), rtol=1e-12, atol=1e-12)
