"""Losses against element-by-element computations of the published formulas."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
import torch
import torch.nn.functional as F

from iag.errors import InputError
from iag.train.losses import LossTerms, dice_loss, focal_loss, heatmap_loss, iag_loss, kl_loss


def loop_heatmap_loss(p, t):
    b, n = p.shape
    focal = 0.0
    dice = 0.0
    for i in range(b):
        inter_pos = card_pos = inter_neg = card_neg = 0.0
        for j in range(n):
            pij, tij = float(p[i, j]), float(t[i, j])
            focal += -0.75 * pij**2 * (1 - tij) * math.log(1 - pij + 1e-6) - 0.25 * (1 - pij) ** 2 * tij * math.log(pij + 1e-6)
            inter_pos += pij * tij
            card_pos += pij + tij
            inter_neg += (1 - pij) * (1 - tij)
            card_neg += 2 - pij - tij
        dice += 1.5 - (inter_pos + 1e-6) / (card_pos + 1e-6) - (inter_neg + 1e-6) / (card_neg + 1e-6)
    return focal / (b * n), dice / b


def loop_kl(a, b):
    total = 0.0
    for i in range(a.shape[0]):
        x = [float(v) for v in a[i].reshape(-1)]
        y = [float(v) for v in b[i].reshape(-1)]
        zx = sum(math.exp(v) for v in x)
        zy = sum(math.exp(v) for v in y)
        total += sum(math.exp(u) / zx * (math.log(math.exp(u) / zx) - math.log(math.exp(v) / zy)) for u, v in zip(x, y))
    return total / a.shape[0]


def make_batch(seed=0, b=3, n=50, c=8):
    g = torch.Generator().manual_seed(seed)
    p = torch.rand(b, n, generator=g, dtype=torch.float64) * 0.98 + 0.01
    t = torch.rand(b, n, generator=g, dtype=torch.float64) ** 2
    f_ia = torch.randn(b, c, 16, generator=g, dtype=torch.float64)
    i_align = torch.randn(b, c, 16, generator=g, dtype=torch.float64)
    logits = torch.randn(b, 17, generator=g, dtype=torch.float64)
    index = torch.randint(0, 17, (b,), generator=g)
    return p, t, f_ia, i_align, logits, index


def test_heatmap_terms_match_loops():
    p, t, *_ = make_batch()
    focal, dice = loop_heatmap_loss(p, t)
    assert focal_loss(p, t).item() == pytest.approx(focal, rel=1e-12)
    assert dice_loss(p, t).item() == pytest.approx(dice, rel=1e-12)
    assert heatmap_loss(p, t).item() == pytest.approx(focal + dice, rel=1e-12)


def test_perfect_binary_prediction_has_small_loss():
    t = torch.zeros(2, 20, dtype=torch.float64)
    t[:, :5] = 1
    assert heatmap_loss(t.clamp(1e-6, 1 - 1e-6), t).item() == pytest.approx(0.5, abs=1e-4)  # dice terms are 1/2 each at best
    assert heatmap_loss(1 - t.clamp(1e-6, 1 - 1e-6), t).item() > 1.0


def test_kl_matches_loop_and_torch_kl_div():
    _, _, f_ia, i_align, *_ = make_batch(1)
    expected = loop_kl(f_ia, i_align)
    assert kl_loss(f_ia, i_align).item() == pytest.approx(expected, rel=1e-10)
    b = f_ia.shape[0]
    reference = F.kl_div(F.log_softmax(i_align.reshape(b, -1), -1), F.softmax(f_ia.reshape(b, -1), -1), reduction="batchmean")
    assert kl_loss(f_ia, i_align).item() == pytest.approx(reference.item(), rel=1e-10)
    assert kl_loss(f_ia, f_ia).item() == pytest.approx(0.0, abs=1e-12)


def test_kl_stable_for_large_features():
    a = torch.randn(2, 512, 16) * 1e4
    value = kl_loss(a, a.flip(-1))
    assert torch.isfinite(value) and value.item() >= 0


def test_iag_loss_weights_and_gradients():
    p, t, f_ia, i_align, logits, index = make_batch(2)
    leaves = [x.clone().requires_grad_(True) for x in (p, f_ia, i_align, logits)]
    output = SimpleNamespace(heatmap=leaves[0], f_ia=leaves[1], i_align=leaves[2], logits=leaves[3])
    terms = iag_loss(output, t, index)
    assert isinstance(terms, LossTerms)
    focal, dice = loop_heatmap_loss(p, t)
    ce = sum(-math.log(math.exp(float(logits[i, index[i]])) / float(torch.exp(logits[i]).sum())) for i in range(len(index))) / len(index)
    kl = loop_kl(f_ia, i_align)
    assert terms.heatmap.item() == pytest.approx(focal + dice, rel=1e-12)
    assert terms.ce.item() == pytest.approx(ce, rel=1e-12)
    assert terms.kl.item() == pytest.approx(kl, rel=1e-10)
    assert terms.total.item() == pytest.approx(focal + dice + 0.3 * ce + 0.5 * kl, rel=1e-10)
    terms.total.backward()
    for leaf in leaves:
        assert leaf.grad is not None and torch.isfinite(leaf.grad).all() and leaf.grad.abs().sum() > 0
    weighted = iag_loss(output, t, index, weights=(2.0, 0.0, 1.0))
    assert weighted.total.item() == pytest.approx(2 * (focal + dice) + kl, rel=1e-10)


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: heatmap_loss(torch.rand(2, 5), torch.rand(2, 6)), r"\[B, N\]"),
        (lambda: kl_loss(torch.rand(2, 4, 16), torch.rand(2, 4, 8)), "same shape"),
    ],
)
def test_bad_shapes(call, match):
    with pytest.raises(InputError, match=match):
        call()


def test_bad_affordance_index():
    p, t, f_ia, i_align, logits, _ = make_batch(3)
    output = SimpleNamespace(heatmap=p, f_ia=f_ia, i_align=i_align, logits=logits)
    with pytest.raises(InputError, match=r"\[0, 16\]"):
        iag_loss(output, t, torch.tensor([0, 1, 17]))
    with pytest.raises(InputError, match="one index per row"):
        iag_loss(output, t, torch.tensor([0, 1]))


