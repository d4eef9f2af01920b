"""A model's input transform (data/preprocess.py): the published code's anti-aliased
resize of 240 x 320 images to 180 x 240 in [-1, 1], in training, prediction,
evaluation and ONNX."""

import json

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from toy_dataset import write_toy_dataset

import hangnet
from hangnet.data.preprocess import InputTransform, preprocess_depth, resize_weights
from hangnet.errors import HangnetError
from hangnet.models.export import export_onnx

PUBLISHED = InputTransform.named("published", (240, 320))


def test_the_resize_weights_against_a_hand_computation():
    """Downscaling 4 : 3, output pixel j sits at source coordinate (j + 0.5) 4/3 - 0.5
    and takes a triangle filter 4/3 pixels wide, normalised: by hand, output 0 is
    0.7 x0 + 0.3 x1, output 1 (x1 + x2) / 2, output 2 (3 x2 + 7 x3 + x4) / 11."""
    w = resize_weights(240, 180)
    assert w.shape == (180, 240)
    assert w[0, :3] == pytest.approx([0.7, 0.3, 0.0])
    assert w[1, :4] == pytest.approx([0.0, 0.5, 0.5, 0.0])
    assert w[2, 1:6] == pytest.approx([0.0, 3 / 11, 7 / 11, 1 / 11, 0.0])
    assert w.sum(1) == pytest.approx(np.ones(180))


def test_the_published_transform_maps_millimetres_as_the_code_does():
    """Clipped at 2 m and scaled to [-1, 1]: 1 m -> 0, 0.5 m -> -0.5, no return and
    beyond 2 m -> 1; a lone near pixel spreads by the separable weights."""
    depth = np.zeros((4, 240, 320), np.uint16)
    depth[0], depth[1], depth[2] = 1000, 500, 3000
    out = PUBLISHED(preprocess_depth(depth))
    assert out.shape == (4, 180, 240) and out.dtype == np.float32
    for k, value in enumerate([0.0, -0.5, 1.0, 1.0]):
        assert out[k] == pytest.approx(np.full((180, 240), value), abs=1e-6)
    # One source pixel at (1, 1) at 0 m, the rest at 2 m: it reaches output (0, 0)
    # with weight 0.3 x 0.3 and output (1, 1) with 0.5 x 0.5 (the weights above).
    dot = np.full((1, 240, 320), 2000, np.uint16)
    dot[0, 1, 1] = 1  # 1 mm: near 0 m (0 would be no return, i.e. 2 m)
    out = PUBLISHED(preprocess_depth(dot))[0]
    assert out[0, 0] == pytest.approx(1 - 2 * 0.09 * (1 - 0.0005), abs=1e-5)
    assert out[1, 1] == pytest.approx(1 - 2 * 0.25 * (1 - 0.0005), abs=1e-5)
    assert out[2, 2] == pytest.approx(1.0, abs=1e-6)


def test_the_resize_is_torchs_anti_aliased_bilinear():
    images = np.random.default_rng(0).random((2, 240, 320)).astype(np.float32)
    reference = F.interpolate(torch.from_numpy(images)[:, None], size=(180, 240),
                              mode="bilinear", antialias=True, align_corners=False)  # fmt: skip
    ours = InputTransform((240, 320), (180, 240))(images)
    assert np.abs(ours - reference[:, 0].numpy()).max() < 1e-4


def test_the_published_transform_needs_240_by_320_images():
    with pytest.raises(HangnetError, match="resizes 240x320 images"):
        InputTransform.named("published", (240, 240))
    with pytest.raises(HangnetError, match="unknown input transform"):
        InputTransform.named("bicubic", (240, 320))
    assert InputTransform.named("plain", (240, 240)).is_identity


@pytest.fixture(scope="module")
def published_model(tmp_path_factory):
    """A HANGnet_classify_published trained for an epoch on 240 x 320 toy images."""
    root = tmp_path_factory.mktemp("published")
    data = write_toy_dataset(root / "toy.zarr", n=48, hw=(240, 320))
    out = hangnet.train(data, "classification", root / "model",
                        architecture="HANGnet_classify_published", epochs=1,
                        batch_size=16, progress=False)  # fmt: skip
    return data, out


def test_a_model_on_240_by_320_images_sees_them_at_180_by_240(published_model):
    data, out = published_model
    meta = json.loads((out / "model.json").read_text())
    assert meta["input_hw"] == [240, 320]
    assert meta["preprocessing"]["resize_hw"] == [180, 240]
    assert meta["preprocessing"]["output_range"] == [-1.0, 1.0]
    assert meta["parameters"] == 2_099_705  # the paper's count, at 180 x 240
    model = hangnet.load_model(out)
    depth_mm = hangnet.open_dataset(data)["depth_mm"][:3]
    x = torch.from_numpy(PUBLISHED(preprocess_depth(depth_mm)))[:, None]
    with torch.no_grad():
        by_hand = torch.sigmoid(model.net(x)["floor_logit"]).numpy()
    assert model.predict_mm(depth_mm)["p_floor"] == pytest.approx(by_hand, abs=1e-6)


def test_a_model_refuses_images_of_another_size(published_model):
    _, out = published_model
    model = hangnet.load_model(out)
    with pytest.raises(HangnetError, match="the model expects 240x320"):
        model.predict_mm(np.zeros((1, 180, 240), np.uint16))


def test_the_onnx_graph_holds_the_transform(published_model, tmp_path):
    _, out = published_model
    diffs = export_onnx(out, tmp_path / "published.onnx")
    assert max(diffs.values()) < 1e-4
