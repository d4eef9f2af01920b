"""The networks of section 3 and the paper's losses, checked by hand."""

import re
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from hangnet.models.architectures import PAPER_PARAMETERS, build, count_parameters, parameter_report
from hangnet.models.nets import HANGnet, HANGnetClassify, HANGnetMulti
from hangnet.training.losses import (
    balanced_class_weights,
    kernels,
    l2_penalty,
    weighted_bce,
    weighted_squared_error,
)


def conv_params(k: int, c_in: int, c_out: int) -> int:
    return k * k * c_in * c_out + c_out  # a k x k kernel per input and output channel, one bias


def dense_params(n_in: int, n_out: int) -> int:
    return n_in * n_out + n_out


# Section 3's trunk: sets 1 and 3 two 3x3x16 convolutions, sets 2 and 4 one 3x3x32.
CHANNELS = [(1, 16), (16, 16), (16, 32), (32, 16), (16, 16), (16, 32)]
TRUNK_CONVS = sum(conv_params(3, c_in, c_out) for c_in, c_out in CHANNELS)


def by_hand(hw: tuple[int, int], heads: tuple[int, ...]) -> int:
    """The paper's layers with 'same' padding: four 2x2 poolings leave 32 x (H // 16) x
    (W // 16) features for the 300-unit dense layer, then the heads on its 300 units."""
    features = 32 * (hw[0] // 16) * (hw[1] // 16)
    return TRUNK_CONVS + dense_params(features, 300) + sum(dense_params(300, n) for n in heads)


# Section 3, verbatim: the regression and the classification network.
PAPER_SENTENCES = {
    "HANGnet": "The total number of learnable parameters of this model is 2 100 707.",
    "HANGnet_classify": "The total number of learnable parameters of this model is 2 099 705.",
}


@pytest.mark.parametrize("hw", [(240, 240), (50, 70)])  # 50 x 70: the poolings floor 3 x 4
def test_parameter_counts_match_a_count_by_hand_from_the_layer_shapes(hw):
    assert TRUNK_CONVS == 18_704  # the convolutions' share that docs/models.md quotes
    assert count_parameters(HANGnet(hw)) == by_hand(hw, (3,))  # X, Y, Z
    assert count_parameters(HANGnetClassify(hw)) == by_hand(hw, (1,))  # the floor logit
    assert count_parameters(HANGnetMulti(hw)) == by_hand(hw, (51 * 3, 1))  # trajectory, logit


def test_the_paper_counts_and_the_report_of_the_difference():
    for name, sentence in PAPER_SENTENCES.items():
        quoted = int(re.search(r"is ([\d ]+)\.", sentence).group(1).replace(" ", ""))
        assert PAPER_PARAMETERS[name] == quoted
        ours = by_hand((240, 240), {"HANGnet": (3,), "HANGnet_classify": (1,)}[name])
        report = parameter_report(name, (240, 240))
        assert report == (f"{name} at 240x240: {ours:,} parameters "
                          f"(paper: {quoted:,}, +{ours - quoted:,})")  # fmt: skip
    # docs/models.md's reason for the difference: the paper's regression total leaves
    # its dense layer 300 x (F + 1) parameters with F not a whole number of 32-channel
    # cells, so no input size reproduces it.
    dense = PAPER_PARAMETERS["HANGnet"] - TRUNK_CONVS - dense_params(300, 3)
    assert dense % 300 == 0 and (dense // 300 - 1) % 32 != 0


def test_the_parameter_table_in_the_docs_is_the_count_by_hand():
    docs = (Path(__file__).parents[1] / "docs" / "models.md").read_text()
    for name, heads in (("HANGnet", (3,)), ("HANGnet_classify", (1,)),
                        ("HANGnet_multi", (153, 1))):  # fmt: skip
        assert f"| {name} | {by_hand((240, 240), heads):,} |" in docs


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


def test_hangres_visible_centroid_finds_a_rendered_square_facing_the_camera():
    """The anchor of HANGres's trajectory, against the project's own renderer:
    a 30 cm square facing the camera, off the optical axis, rendered by
    `Camera.depth_mm` into the paper scene. Its centroid is its centre, to
    within the pixels' rounding at its edges (6.7 mm pixels at 1.4 m: under
    1.5 mm on a 45-pixel square). Weighting pixels by their distance from
    the eye, not their depth, would move it 4 mm towards the far edge."""
    from hangnet.config import Config
    from hangnet.data.preprocess import preprocess_depth
    from hangnet.models.res import HANGres
    from hangnet.sim.camera import Camera
    from hangnet.sim.world import World

    cfg = Config()
    camera = Camera.from_config(cfg.camera)
    scene = camera.scene_depth(World.from_config(cfg.scene))
    pose = torch.tensor(camera.world_from_camera, dtype=torch.float32)
    right, down, axis, eye = pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3]
    centre = eye + 1.4 * axis + 0.4 * right - 0.1 * down  # 60 pixels right of the centre
    corners = [centre + 0.15 * (su * right + sv * down) for su, sv in
               ((-1, -1), (1, -1), (1, 1), (-1, 1))]  # fmt: skip
    depth = camera.depth_mm(torch.stack(corners)[None], torch.tensor([[0, 1, 2], [0, 2, 3]]),
                            scene)  # fmt: skip
    net = HANGres((camera.height, camera.width), camera.attrs(), crop=128, downsample=2,
                  anchor=True).set_scene(preprocess_depth(camera.to_mm(scene)))  # fmt: skip
    full = net.point_map(torch.from_numpy(preprocess_depth(depth))[:, None])
    assert 1500 < full[0, 3].sum() < 2500  # the square's ~45 x 45 pixels, all in the crop
    found = net.visible_centroid(full)[0]
    assert torch.linalg.norm(found - centre) < 1.5e-3


def test_hangres_anchor_sets_the_trajectory_base_and_keeps_the_weights():
    """With `anchor`, a head that outputs zeros predicts the visible centroid at
    every frame; the weights are the same tensors, so a model trained without
    an anchor loads into one with it."""
    from hangnet.models.res import HANGres

    camera = {"width": 32, "height": 32, "fx": 30.0, "fy": 30.0, "cx": 16.0, "cy": 16.0,
              "world_from_camera": [[0, 0, -1, 1.5], [1, 0, 0, 0], [0, -1, 0, 1.2],
                                    [0, 0, 0, 1]]}  # fmt: skip
    plain = HANGres((32, 32), camera, crop=24)
    anchored = HANGres((32, 32), camera, crop=24, anchor=True)
    assert plain.state_dict().keys() == anchored.state_dict().keys()
    anchored.load_state_dict(plain.state_dict())
    with torch.no_grad():
        anchored.trajectory_head.weight.zero_()
        anchored.trajectory_head.bias.zero_()
    x = torch.ones(2, 1, 32, 32)
    x[0, 0, 10:20, 12:18] = 0.7  # a garment at 1.4 m; the second image has none
    anchored.eval()
    out = anchored(x)["trajectory"]
    centroid = anchored.visible_centroid(anchored.point_map(x))
    torch.testing.assert_close(out, centroid[:, None].expand(-1, 51, -1))
    assert abs(float(centroid[0, 0]) - (1.5 - 1.4)) < 1e-5  # X: 1.4 m in front of the eye


# The published code's layout (nets.LAYOUTS): the input padded by 1; sets 1 and 3
# 'same', sets 2 and 4 'valid'; 500 dense units. At 180 x 240: 182 x 242, then
# 91 x 121, 89 -> 44 x 59, 22 x 29, 20 -> 10 x 13: 32 x 10 x 13 = 4,160 features.
PUBLISHED_FEATURES = 32 * 10 * 13


@pytest.mark.parametrize(
    "name, heads", [("HANGnet_published", (3,)), ("HANGnet_classify_published", (1,))]
)
def test_the_published_layout_has_the_papers_exact_counts(name, heads):
    ours = (
        TRUNK_CONVS
        + dense_params(PUBLISHED_FEATURES, 500)
        + sum(dense_params(500, n) for n in heads)
    )
    paper = {"HANGnet_published": 2_100_707, "HANGnet_classify_published": 2_099_705}[name]
    assert ours == paper  # the hand count is the paper's
    net = build(name, (180, 240))
    assert count_parameters(net) == paper
    assert parameter_report(name, (180, 240)).endswith("(paper: " + f"{paper:,}, +0)")
    pools = [m for m in net.trunk.features if isinstance(m, nn.MaxPool2d)]
    shapes = []
    hooks = [p.register_forward_hook(lambda m, i, o: shapes.append(tuple(o.shape[1:])))
             for p in pools]  # fmt: skip
    with torch.no_grad():
        out = net(torch.rand(2, 1, 180, 240))
    for h in hooks:
        h.remove()
    assert shapes == [(16, 91, 121), (32, 44, 59), (16, 22, 29), (32, 10, 13)]
    assert next(iter(out.values())).shape[0] == 2


def test_an_architecture_serves_its_own_task_only():
    from hangnet.errors import HangnetError
    from hangnet.training.recipes import TrainConfig

    cfg = TrainConfig.for_task("classification", architecture="HANGnet_classify_published")
    assert cfg.architecture_name() == "HANGnet_classify_published"
    with pytest.raises(HangnetError, match="HANGres is a multi network: use --task multi"):
        TrainConfig.for_task("classification", architecture="HANGres")
    with pytest.raises(HangnetError, match="unknown architecture 'HANGnet2'"):
        TrainConfig.for_task("regression", architecture="HANGnet2")
    with pytest.raises(ValueError, match="too small"):
        build("HANGnet_classify_published", (32, 32))
