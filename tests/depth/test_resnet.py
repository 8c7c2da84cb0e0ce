"""ResNet encoder: torchvision key names and shapes, ImageNet weight loading, clear errors."""

import pytest
import torch

from depth.errors import WeightsError
from depth.resnet import BasicBlock, ResNetEncoder, load_imagenet_weights


def _torchvision_resnet18_shapes(in_ch: int = 3) -> dict[str, tuple]:
    """torchvision.models.resnet18().state_dict() without fc.*, written out from its definition."""
    shapes: dict[str, tuple] = {}

    def conv_bn(conv: str, bn: str, out_ch: int, in_c: int, k: int):
        shapes[f"{conv}.weight"] = (out_ch, in_c, k, k)
        for s in ("weight", "bias", "running_mean", "running_var"):
            shapes[f"{bn}.{s}"] = (out_ch,)
        shapes[f"{bn}.num_batches_tracked"] = ()

    conv_bn("conv1", "bn1", 64, in_ch, 7)
    in_c = 64
    for layer, out_ch in zip((1, 2, 3, 4), (64, 128, 256, 512)):
        for block in (0, 1):
            p = f"layer{layer}.{block}"
            conv_bn(f"{p}.conv1", f"{p}.bn1", out_ch, in_c if block == 0 else out_ch, 3)
            conv_bn(f"{p}.conv2", f"{p}.bn2", out_ch, out_ch, 3)
            if block == 0 and layer > 1:
                conv_bn(f"{p}.downsample.0", f"{p}.downsample.1", out_ch, in_c, 1)
        in_c = out_ch
    return shapes


def _fake_torchvision_file(tmp_path, encoder: ResNetEncoder, name="resnet18.pth"):
    """A torchvision-format file (with the classifier) made from a random encoder of ours."""
    sd = {k: v.clone() for k, v in encoder.state_dict().items()}
    sd["fc.weight"] = torch.randn(1000, 512)
    sd["fc.bias"] = torch.randn(1000)
    path = tmp_path / name
    torch.save(sd, path)
    return path, sd


def test_resnet18_keys_and_shapes_match_torchvision():
    expected = _torchvision_resnet18_shapes()
    assert len(expected) == 120  # torchvision's 122 keys minus fc.weight, fc.bias
    got = {k: tuple(v.shape) for k, v in ResNetEncoder(18).state_dict().items()}
    assert got == expected


def test_resnet34_and_six_channel_variants():
    sd34 = ResNetEncoder(34).state_dict()
    assert "layer3.5.conv2.weight" in sd34 and "layer4.2.bn2.running_var" in sd34
    assert sum(1 for k in sd34 if k.endswith("conv1.weight")) == 1 + 16  # stem + one per block
    six = {k: tuple(v.shape) for k, v in ResNetEncoder(18, num_input_images=2).state_dict().items()}
    assert six == _torchvision_resnet18_shapes(in_ch=6)


def test_feature_pyramid_shapes():
    feats = ResNetEncoder(18).eval()(torch.rand(2, 3, 64, 96))
    assert [tuple(f.shape) for f in feats] == [
        (2, 64, 32, 48), (2, 64, 16, 24), (2, 128, 8, 12), (2, 256, 4, 6), (2, 512, 2, 3)
    ]


def test_bad_num_layers():
    with pytest.raises(ValueError, match="num_layers"):
        ResNetEncoder(50)


def test_load_torchvision_format_state_dict(tmp_path):
    src = ResNetEncoder(18)
    path, sd = _fake_torchvision_file(tmp_path, src)
    dst = ResNetEncoder(18)
    load_imagenet_weights(dst, path)
    for k, v in dst.state_dict().items():
        torch.testing.assert_close(v, sd[k], rtol=0, atol=0)


def test_six_channel_load_repeats_and_halves_rgb_filters(tmp_path):
    src = ResNetEncoder(18)
    path, sd = _fake_torchvision_file(tmp_path, src)
    pose_enc = ResNetEncoder(18, num_input_images=2)
    load_imagenet_weights(pose_enc, path, num_input_images=2)
    W = sd["conv1.weight"]
    torch.testing.assert_close(pose_enc.conv1.weight.detach(), torch.cat([W, W], dim=1) / 2, rtol=0, atol=0)
    # the reason for halving: a pair of identical frames gives the single-image (ImageNet) response
    x = torch.randn(1, 3, 64, 64)
    src.eval(), pose_enc.eval()
    with torch.no_grad():
        torch.testing.assert_close(pose_enc(torch.cat([x, x], 1))[-1], src(x)[-1], rtol=1e-4, atol=1e-5)


def test_missing_and_unexpected_keys_are_listed(tmp_path):
    sd = ResNetEncoder(18).state_dict()
    del sd["layer3.1.bn2.running_var"]
    sd["layer5.0.conv1.weight"] = torch.zeros(1)
    path = tmp_path / "bad.pth"
    torch.save(sd, path)
    with pytest.raises(WeightsError) as err:
        load_imagenet_weights(ResNetEncoder(18), path)
    msg = str(err.value)
    assert str(path) in msg
    assert "missing keys: layer3.1.bn2.running_var" in msg
    assert "unexpected keys: layer5.0.conv1.weight" in msg


def test_resnet34_file_into_resnet18_lists_extra_blocks(tmp_path):
    path = tmp_path / "r34.pth"
    torch.save(ResNetEncoder(34).state_dict(), path)
    with pytest.raises(WeightsError, match=r"unexpected keys: .*layer1\.2\.bn1\.bias"):
        load_imagenet_weights(ResNetEncoder(18), path)


def test_shape_mismatch_is_listed(tmp_path):
    sd = ResNetEncoder(18).state_dict()
    sd["conv1.weight"] = torch.zeros(64, 4, 7, 7)
    path = tmp_path / "shape.pth"
    torch.save(sd, path)
    with pytest.raises(WeightsError, match=r"shape mismatch: conv1\.weight \(file \(64, 4, 7, 7\), encoder \(64, 3, 7, 7\)\)"):
        load_imagenet_weights(ResNetEncoder(18), path)


def test_missing_and_corrupt_files(tmp_path):
    with pytest.raises(WeightsError, match="not found"):
        load_imagenet_weights(ResNetEncoder(18), tmp_path / "nope.pth")
    path, _ = _fake_torchvision_file(tmp_path, ResNetEncoder(18))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(WeightsError, match="cannot read"):
        load_imagenet_weights(ResNetEncoder(18), path)


def test_num_input_images_must_match_encoder(tmp_path):
    path, _ = _fake_torchvision_file(tmp_path, ResNetEncoder(18))
    with pytest.raises(ValueError, match="num_input_images=2"):
        load_imagenet_weights(ResNetEncoder(18), path, num_input_images=2)


def test_basic_block_gradcheck():
    torch.manual_seed(0)
    block = BasicBlock(2, 3, stride=2).double().eval()
    with torch.no_grad():  # non-trivial BN statistics, so the check covers the affine part
        for bn in (block.bn1, block.bn2, block.downsample[1]):
            bn.running_mean.uniform_(-0.5, 0.5)
            bn.running_var.uniform_(0.5, 2.0)
    x = torch.randn(1, 2, 6, 6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(block, (x,), eps=1e-6, atol=1e-5)
