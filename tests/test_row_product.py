"""iag.network.layers.row_product: the products of the point branch and the decoder."""

from __future__ import annotations

import pytest
import torch
from torch.profiler import ProfilerActivity, profile

from iag.network.layers import RowLinear, row_product, row_weight_gradient


def _operands(rows: int, cin: int, cout: int, dtype=torch.float32):
    g = torch.Generator().manual_seed(rows * 1000 + cin)
    return (torch.randn(rows, cin, generator=g, dtype=dtype), torch.randn(cout, cin, generator=g, dtype=dtype),
            torch.randn(cout, generator=g, dtype=dtype))


def _ops_run(fn) -> set[str]:
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        fn()
    return {event.key for event in prof.key_averages()}


@pytest.mark.parametrize("rows, cin, cout", [(300, 96, 128), (2048, 512, 64), (257, 3, 5), (1, 6, 512)])
def test_values_equal_the_float64_product(rows, cin, cout):
    x, w, b = _operands(rows, cin, cout)
    expected = x.double() @ w.double().t()
    for context in (torch.inference_mode, torch.no_grad, torch.enable_grad):
        with context():
            got, plain = row_product(x, w, b), row_product(x, w)
        assert got.shape == (rows, cout) and got.is_contiguous() and got.dtype == torch.float32
        torch.testing.assert_close(got.double(), expected + b.double(), rtol=1e-5, atol=1e-4)
        torch.testing.assert_close(plain.double(), expected, rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("rows, cin, cout", [(300, 96, 128), (4096, 6, 512), (64, 512, 17)])
def test_gradients_equal_float64_autograd(rows, cin, cout):
    x, w, b = _operands(rows, cin, cout)
    grad = torch.randn(rows, cout, generator=torch.Generator().manual_seed(7))

    def grads(dtype):
        leaves = [t.detach().to(dtype).clone().requires_grad_() for t in (x, w, b)]
        out = row_product(*leaves) if dtype == torch.float32 else torch.addmm(leaves[2], leaves[0], leaves[1].t())
        (out * grad.to(dtype)).sum().backward()
        return [t.grad for t in leaves]

    for got, expected in zip(grads(torch.float32), grads(torch.float64)):
        scale = expected.abs().max().item()
        assert (got.double() - expected).abs().max() <= 1e-5 * scale


def test_a_cpu_float32_product_runs_in_onednn_and_others_in_torch():
    x, w, b = _operands(512, 64, 96)
    if torch.backends.mkldnn.is_available():
        assert "mkldnn::_linear_pointwise" in _ops_run(lambda: row_product(x, w, b))
    torch.backends.mkldnn.enabled = False
    try:
        ran = _ops_run(lambda: row_product(x, w, b))
    finally:
        torch.backends.mkldnn.enabled = True
    assert "mkldnn::_linear_pointwise" not in ran and "aten::addmm" in ran
    # float64 (the gradient tests' precision) is torch's product, to the last bit
    x64, w64, b64 = (t.double() for t in (x, w, b))
    assert torch.equal(row_product(x64, w64, b64), torch.addmm(b64, x64, w64.t()))
    assert row_product(x[:0], w, b).shape == (0, 96)


def test_only_the_needed_gradients_are_made():
    x, w, b = _operands(100, 8, 4)
    w.requires_grad_()
    row_product(x, w, b).sum().backward()
    assert w.grad is not None and x.grad is None and b.grad is None


# whole lines of 128 pixels; lines and rows left over; fewer rows than a line
@pytest.mark.parametrize("rows, k, n", [(16384, 64, 96), (4096, 6, 512), (1000, 96, 128), (3, 5, 7)])
def test_weight_gradient_is_the_float64_sum_over_rows(rows, k, n):
    g = torch.Generator().manual_seed(k)
    grad, x = torch.randn(rows, n, generator=g), torch.randn(rows, k, generator=g)
    got = row_weight_gradient(grad, x)
    expected = grad.double().t() @ x.double()
    assert got.shape == (n, k) and got.dtype == torch.float32
    assert (got.double() - expected).abs().max() <= 1e-5 * expected.abs().max()
    if torch.backends.mkldnn.is_available():
        assert "aten::convolution_backward" in _ops_run(lambda: row_weight_gradient(grad, x))
    assert torch.equal(row_weight_gradient(grad.double(), x.double()), grad.double().t() @ x.double())


def test_row_linear_is_nn_linear_through_onednn():
    torch.manual_seed(0)
    plain = torch.nn.Linear(48, 20)
    ours = RowLinear(48, 20)
    ours.load_state_dict(plain.state_dict())
    assert list(ours.state_dict()) == ["weight", "bias"]
    x = torch.randn(3, 70, 48, dtype=torch.float64)
    expected_out = torch.nn.functional.linear(x, plain.weight.double(), plain.bias.double())
    x32 = x.float().requires_grad_()
    out = ours(x32)
    torch.testing.assert_close(out.double(), expected_out, rtol=1e-5, atol=1e-5)
    grad = torch.randn_like(out)
    out.backward(grad)
    g64 = grad.double().reshape(-1, 20)
    torch.testing.assert_close(ours.weight.grad.double(), g64.t() @ x.reshape(-1, 48), rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(ours.bias.grad.double(), g64.sum(0), rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(x32.grad.double(), (g64 @ plain.weight.double()).view_as(x), rtol=1e-5, atol=1e-5)
    if torch.backends.mkldnn.is_available():
        assert "mkldnn::_linear_pointwise" in _ops_run(lambda: ours(x32))
