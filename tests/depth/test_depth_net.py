"""DepthNet: multi-scale shapes, depth bounds, input handling, gradients, bad input."""

import pytest
import torch

from depth import DepthNet, ModelConfig
from depth.depth_net import DepthDecoder
from depth.image_input import IMAGENET_MEAN, IMAGENET_STD

H, W = 64, 96  # W != H on purpose: a transposed layout fails the shape checks


@pytest.fixture(scope="module")
def net():
    torch.manual_seed(0)
    return DepthNet(ModelConfig(width=W, height=H))


def _images(b=2, seed=0):
    return torch.rand(b, 3, H, W, generator=torch.Generator().manual_seed(seed))


def test_train_mode_returns_four_scales_full_resolution_first(net):
    net.train()
    out = net(_images())
    assert isinstance(out, list) and len(out) == 4
    assert [tuple(d.shape) for d in out] == [(2, 1, 64, 96), (2, 1, 32, 48), (2, 1, 16, 24), (2, 1, 8, 12)]
    net.eval()


def test_eval_mode_returns_one_full_resolution_depth(net):
    net.eval()
    with torch.no_grad():
        out = net(_images(3))
    assert isinstance(out, torch.Tensor) and out.shape == (3, 1, H, W) and out.dtype == torch.float32


def test_num_scales_follows_config():
    net = DepthNet(ModelConfig(width=W, height=H, num_scales=2)).train()
    assert [tuple(d.shape[-2:]) for d in net(_images(1))] == [(64, 96), (32, 48)]


def test_disparity_to_depth_maps_unit_interval_onto_depth_range(net):
    x = torch.tensor([0.0, 0.5, 1.0])
    d = net.disparity_to_depth(x)
    torch.testing.assert_close(d[0], torch.tensor(100.0))
    torch.testing.assert_close(d[2], torch.tensor(0.1))
    # depth = 1 / (a x + b) with a = 1/0.1 - 1/100, b = 1/100
    torch.testing.assert_close(d[1], torch.tensor(1.0 / (0.5 * (10.0 - 0.01) + 0.01)))
    torch.testing.assert_close(net.depth_to_disparity(d), x, atol=1e-6, rtol=0)


def test_depth_stays_within_range_even_for_saturated_outputs(net):
    net.eval()
    with torch.no_grad():
        d = net(_images())
        assert d.min() >= 0.1 and d.max() <= 100.0
        head = net.decoder.dispconv[0]
        old = head.bias.clone()
        for bias, bound in ((1e4, 0.1), (-1e4, 100.0)):  # sigmoid saturates at 1 / 0
            head.bias.fill_(bias)
            torch.testing.assert_close(net(_images()), torch.full((2, 1, H, W), bound))
        head.bias.copy_(old)


def test_uint8_and_float_inputs_agree(net):
    net.eval()
    img_u8 = (torch.rand(1, 3, H, W, generator=torch.Generator().manual_seed(3)) * 255).round().to(torch.uint8)
    with torch.no_grad():
        torch.testing.assert_close(net(img_u8), net(img_u8.float() / 255), rtol=1e-6, atol=1e-6)


def test_imagenet_normalisation_is_inside(net):
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    img = mean.expand(1, 3, H, W)
    torch.testing.assert_close(net.normalize(img), torch.zeros(1, 3, H, W), atol=1e-6, rtol=0)
    torch.testing.assert_close(net.normalize(img + std), torch.ones(1, 3, H, W), atol=1e-6, rtol=0)
    # the encoder sees the normalised image: encode(img) == encoder(normalised)
    net.eval()
    x = _images(1)
    with torch.no_grad():
        torch.testing.assert_close(net.encode(x)[-1], net.encoder((x - mean) / std)[-1], rtol=1e-5, atol=1e-5)
    # constants, not weights: they stay out of the state dict (and out of torchvision key space)
    assert not any("mean" in k and "normalize" in k for k in net.state_dict())


def test_encode_returns_the_feature_pyramid(net):
    net.eval()
    with torch.no_grad():
        feats = net.encode(_images(1))
    assert [f.shape[1] for f in feats] == [64, 64, 128, 256, 512]
    assert [tuple(f.shape[-2:]) for f in feats] == [(32, 48), (16, 24), (8, 12), (4, 6), (2, 3)]


def test_depth_and_descriptor_share_one_encoder_pass(net):
    net.eval()
    x = _images(2)
    with torch.no_grad():
        depth, desc = net.depth_and_descriptor(x)
        torch.testing.assert_close(depth, net(x))
        pooled = net.encode(x)[-1].mean(dim=(2, 3))
    assert desc.shape == (2, 512)
    torch.testing.assert_close(desc, pooled / pooled.norm(dim=1, keepdim=True))


def test_gradients_reach_every_parameter_in_training(net):
    net.train()
    net.zero_grad()
    sum(d.mean() for d in net(_images())).backward()
    no_grad = [n for n, p in net.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert no_grad == []
    net.zero_grad()
    net.eval()


def test_decoder_gradcheck_float64():
    torch.manual_seed(0)
    dec = DepthDecoder(num_ch_enc=(1, 1, 1, 1, 2), num_scales=2, num_ch_dec=(1, 1, 1, 1, 1)).double()
    sizes = [(32, 32), (16, 16), (8, 8), (4, 4), (2, 2)]  # a 64x64 image's pyramid
    feats = [torch.randn(1, c, h, w, dtype=torch.float64) for c, (h, w) in zip((1, 1, 1, 1, 2), sizes)]
    top = feats[-1].clone().requires_grad_(True)
    skip = feats[2].clone().requires_grad_(True)

    def f(top, skip):
        out = dec([feats[0], feats[1], skip, feats[3], top], all_scales=True)
        # a sparse subset of pixels keeps the Jacobian small (one backward per output element)
        return out[0][..., ::8, ::8], out[1][..., ::8, ::8]

    assert torch.autograd.gradcheck(f, (top, skip), eps=1e-6, atol=1e-5)


@pytest.mark.parametrize(
    "image, match",
    [
        (torch.rand(1, 4, H, W), r"image must have shape \(B, 3, H, W\)"),
        (torch.rand(3, H, W), r"image must have shape \(B, 3, H, W\)"),
        (torch.rand(0, 3, H, W), "image is empty"),
        (torch.rand(1, 3, 0, W), "image is empty"),
        (torch.rand(1, 3, 60, W), "multiples of 32"),
        (torch.rand(1, 3, 32, W), "at least 64"),
        (torch.full((1, 3, H, W), float("nan")), "image contains NaN or Inf"),
        (torch.full((1, 3, H, W), float("inf")), "image contains NaN or Inf"),
        (torch.rand(1, 3, H, W) * 255, r"image float values must lie in \[0, 1\]"),
        (torch.zeros(1, 3, H, W, dtype=torch.int32), "uint8 or floating point"),
    ],
)
def test_bad_input_is_a_value_error_naming_the_argument(net, image, match):
    with pytest.raises(ValueError, match=match):
        net(image)


def test_bad_config():
    with pytest.raises(ValueError, match="min_depth < max_depth"):
        DepthNet(ModelConfig(min_depth=10.0, max_depth=1.0))
    with pytest.raises(ValueError, match="num_scales"):
        DepthNet(ModelConfig(num_scales=0))


def test_public_interface_of_the_package():
    import depth

    for name in ("DepthNet", "PoseNet", "save_checkpoint", "load_checkpoint", "Checkpoint", "CheckpointError",
                 "DepthPredictor", "ModelConfig", "pose_vec_to_mat"):
        assert name in depth.__all__ and getattr(depth, name) is not None
    assert issubclass(depth.CheckpointError, ValueError)
