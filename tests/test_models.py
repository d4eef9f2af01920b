"""The networks of section 3 and the paper's losses, checked by hand."""

import numpy as np
import pytest
import torch
from torch import nn

from hangnet.models.nets import (
    PAPER_PARAMETERS,
    HANGnet,
    HANGnetClassify,
    HANGnetMulti,
    build,
    count_parameters,
    parameter_report,
)
from hangnet.train.losses import (
    balanced_class_weights,
    kernels,
    l2_penalty,
    weighted_bce,
    weighted_squared_error,
)


def test_parameter_counts_at_240x240_with_same_padding():
    assert count_parameters(HANGnet((240, 240))) == 2_179_907
    assert count_parameters(HANGnetClassify((240, 240))) == 2_179_305
    assert PAPER_PARAMETERS == {"HANGnet": 2_100_707, "HANGnet_classify": 2_099_705}
    assert "2,179,907 parameters (paper: 2,100,707, +79,200)" in parameter_report(
        "HANGnet", (240, 240)
    )


def test_trunk_layers_follow_section_3():
    net = HANGnet((240, 240))
    convs = [m for m in net.trunk.features if isinstance(m, nn.Conv2d)]
    assert [c.out_channels for c in convs] == [16, 16, 32, 16, 16, 32]
    assert all(c.kernel_size == (3, 3) for c in convs)
    pools = [m for m in net.trunk.features if isinstance(m, nn.MaxPool2d)]
    assert len(pools) == 4 and all(p.kernel_size == 2 and p.stride == 2 for p in pools)
    assert sum(isinstance(m, nn.ELU) for m in net.trunk.features) == 6
    shapes = []
    hooks = [p.register_forward_hook(lambda m, i, o: shapes.append(tuple(o.shape))) for p in pools]
    with torch.no_grad():
        out = net(torch.rand(2, 1, 240, 240))
    for h in hooks:
        h.remove()
    assert shapes == [(2, 16, 120, 120), (2, 32, 60, 60), (2, 16, 30, 30), (2, 32, 15, 15)]
    assert net.trunk.dense[0].in_features == 7200 and net.trunk.dense[0].out_features == 300
    assert out["com"].shape == (2, 3)
    assert isinstance(net.head[-1], nn.ELU)  # the paper's ELU output


def test_pooling_before_the_last_elu_of_a_set_is_the_paper_order():
    """max-pool(ELU(x)) = ELU(max-pool(x)): same outputs and gradients as the paper's order."""
    torch.manual_seed(0)
    net = HANGnetClassify((64, 64))
    paper_order, layers = [], list(net.trunk.features)
    for m in layers:
        if isinstance(m, nn.ELU) and isinstance(paper_order[-1], nn.MaxPool2d):
            paper_order.insert(-1, m)  # the ELU back before the pool
        else:
            paper_order.append(m)
    assert [type(m) for m in paper_order] != [type(m) for m in layers]
    paper = nn.Sequential(*paper_order)
    x = torch.randn(4, 1, 64, 64)
    ours = net.trunk.features(x)
    theirs = paper(x)
    torch.testing.assert_close(ours, theirs, rtol=0, atol=0)
    w = net.trunk.features[0].weight
    g_ours = torch.autograd.grad(ours.square().sum(), w)[0]
    g_theirs = torch.autograd.grad(theirs.square().sum(), w)[0]
    torch.testing.assert_close(g_ours, g_theirs, rtol=1e-5, atol=1e-6)


def test_heads_and_output_shapes():
    x = torch.rand(3, 1, 48, 64)
    with torch.no_grad():
        assert HANGnetClassify((48, 64))(x)["floor_logit"].shape == (3,)
        multi = HANGnetMulti((48, 64))(x)
    assert multi["trajectory"].shape == (3, 51, 3) and multi["floor_logit"].shape == (3,)
    with pytest.raises(ValueError, match="too small"):
        build("HANGnet", (8, 8))


def test_eq1_weighted_squared_error_by_hand():
    pred = torch.tensor([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]])
    target = torch.tensor([[0.0, 0.0, 0.0], [1.0, -1.0, 2.0]])
    w = (0.033, 0.033, 0.33)
    by_hand = ((0.033 * 1 + 0.033 * 4 + 0.33 * 9) + (0.033 * 1 + 0.033 * 1 + 0.33 * 4)) / 2
    assert weighted_squared_error(pred, target, w).item() == pytest.approx(by_hand, rel=1e-6)


def test_weighted_bce_by_hand():
    floor = np.array([1, 1, 1, 0])
    weights = balanced_class_weights(floor)
    assert weights == pytest.approx((4 / 2, 4 / 6))  # N / (2 N_c)
    logit = torch.tensor([2.0, -1.0, 0.0, 0.5])
    p = 1 / (1 + np.exp(-logit.numpy().astype(np.float64)))
    bce = -np.where(floor == 1, np.log(p), np.log(1 - p))
    by_hand = np.mean(np.where(floor == 1, 4 / 6, 4 / 2) * bce)
    got = weighted_bce(logit, torch.from_numpy(floor), weights).item()
    assert got == pytest.approx(by_hand, rel=1e-6)


def test_a_class_with_no_samples_gets_weight_zero_not_a_crash():
    assert balanced_class_weights(np.ones(5, np.uint8)) == (0.0, 1.0)
    loss = weighted_bce(torch.zeros(5), torch.ones(5, dtype=torch.long), (0.0, 1.0))
    assert loss.item() == pytest.approx(np.log(2), rel=1e-6)


def test_l2_penalty_is_keras_l2_and_equals_adam_weight_decay_on_kernels():
    net = HANGnetClassify((16, 16))
    by_hand = 0.01 * sum(float((m.weight.detach().double() ** 2).sum()) for m in net.modules()
                         if isinstance(m, nn.Conv2d | nn.Linear))  # fmt: skip
    assert l2_penalty(net, 0.01).item() == pytest.approx(by_hand, rel=1e-5)
    assert len(kernels(net)) == 8  # six convolutions, the dense layer and the output

    # Adam's weight_decay=wd adds wd * w to each gradient before its update, so the
    # gradient with the explicit 0.01 penalty must equal the plain one + 0.02 w.
    x, y = torch.rand(4, 1, 16, 16), torch.tensor([0, 1, 1, 0])

    def gradients(l2):
        net.zero_grad()
        loss = weighted_bce(net(x)["floor_logit"], y, (1.0, 1.0)) + l2_penalty(net, l2)
        loss.backward()
        return {n: p.grad.clone() for n, p in net.named_parameters()}

    explicit, plain = gradients(0.01), gradients(0.0)
    is_kernel = {n: any(p is k for k in kernels(net)) for n, p in net.named_parameters()}
    for name, p in net.named_parameters():
        decay = 0.02 * p.detach() if is_kernel[name] else 0.0
        torch.testing.assert_close(explicit[name], plain[name] + decay, rtol=1e-5, atol=1e-7)
    assert sum(is_kernel.values()) == 8 and not is_kernel["head.bias"]
