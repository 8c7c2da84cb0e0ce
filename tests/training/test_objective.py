"""The combined V1 / V3 objective: config, which terms each mode and ablation switch trains, input
checks, reproducibility, gradients, and a "loss goes down" run on two real 7-Scenes frames."""

from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from depth import geometry as g
from scvo_base.config import config_from_dict, config_to_dict
from training.objective import TERMS, LossConfig, active_terms, compute_objective

B, H, W, R = 2, 24, 32, 2
K = torch.tensor([[30.0, 0.0, 15.3], [0.0, 26.0, 11.8], [0.0, 0.0, 1.0]])


def _batch(dtype=torch.float32, seed=0, requires_grad=False):
    gen = torch.Generator().manual_seed(seed)
    smooth = lambda x: torch.nn.functional.avg_pool2d(x, 3, 1, 1, count_include_pad=False)  # noqa: E731
    tgt = smooth(torch.rand(B, 3, H, W, generator=gen, dtype=dtype))
    refs = [smooth(torch.rand(B, 3, H, W, generator=gen, dtype=dtype)) for _ in range(R)]
    depth_tgt = (torch.rand(B, 1, H, W, generator=gen, dtype=dtype) * 2 + 1).requires_grad_(requires_grad)
    depth_refs = [(torch.rand(B, 1, H, W, generator=gen, dtype=dtype) * 2 + 1).requires_grad_(requires_grad) for _ in range(R)]
    vecs = [(torch.randn(B, 6, generator=gen, dtype=dtype) * 0.02).requires_grad_(requires_grad) for _ in range(R)]
    pseudo = torch.rand(B, 1, H, W, generator=gen, dtype=dtype) * 3 + 0.5
    return dict(tgt=tgt, refs=refs, K=K.to(dtype), depth_tgt=depth_tgt, depth_refs=depth_refs, vecs=vecs, pseudo=pseudo)


def cfg(**kw) -> LossConfig:
    """LossConfig with sampling budgets sized for 24 x 32 test images."""
    return LossConfig(**{"ern_num_anchors": 300, **kw})


def _run(batch, config, seed=0, **override):
    T = [g.pose_vec_to_mat(v) for v in batch["vecs"]]
    args = dict(
        tgt=batch["tgt"], refs=batch["refs"], K=batch["K"], depth_tgt=batch["depth_tgt"], depth_refs=batch["depth_refs"],
        T_ref_tgt=T, T_tgt_ref=[g.invert_pose(t) for t in T], pseudo_depth_tgt=batch["pseudo"], cfg=config,
        generator=torch.Generator().manual_seed(seed),
    )
    args.update(override)
    return compute_objective(**args)


# --- config -------------------------------------------------------------------------------------


def test_defaults_are_the_paper_weights_and_config_round_trips():
    cfg = LossConfig()
    assert (cfg.photo_weight, cfg.geometry_weight, cfg.normal_weight, cfg.ranking_weight, cfg.relative_normal_weight) == (1, 0.5, 0.1, 0.1, 0.1)
    assert cfg.smooth_weight == 0.1 and cfg.photo_l1_weight == 0.15 and cfg.ranking_tau == 0.15 and cfg.old_ranking_tau == 0.03
    assert cfg.dynamic_ratio == 0.2 and cfg.num_scales == 1 and cfg.mode == "v3"
    back = config_from_dict(LossConfig, config_to_dict(cfg))
    assert back == cfg
    assert config_from_dict(LossConfig, {"mode": "v1", "ranking_dynamic_pairs": 64}).ranking_dynamic_pairs == 64


@pytest.mark.parametrize(
    "bad, match",
    [({"mode": "v2"}, "mode"), ({"dynamic_ratio": 1.2}, "dynamic_ratio"), ({"ssim_window": 4}, "ssim_window"),
     ({"photo_weight": -1}, "photo_weight"), ({"ern_min_distance": 9, "ern_max_distance": 3}, "ern_min_distance"),
     ({"photo_wieght": 1.0}, "unknown key")],
)
def test_bad_config_values_are_value_errors(bad, match):
    with pytest.raises(ValueError, match=match):
        config_from_dict(LossConfig, bad)


def test_modes_and_ablation_switches_enable_exactly_the_papers_terms():
    on = lambda *names: {t: t in names for t in TERMS}  # noqa: E731
    base = ("photo", "geometry")
    assert active_terms(LossConfig()) == on(*base, "normal", "ranking", "relative_normal")  # full V3
    assert active_terms(LossConfig(mode="v1")) == on(*base, "smooth")  # pure SC-Depth V1
    assert active_terms(LossConfig(mode="v1", drr=True, lsr=True)) == on(*base, "smooth")  # V3 switches ignored
    assert active_terms(LossConfig(drr=False)) == on(*base, "normal", "relative_normal")  # no DRR
    assert active_terms(LossConfig(lsr=False)) == on(*base, "smooth", "ranking")  # no LSR = baseline + DRR
    assert active_terms(LossConfig(lsr=False, drr=False)) == active_terms(LossConfig(mode="v1"))
    assert active_terms(LossConfig(lsr_smoothness_instead_of_normal=True)) == on(*base, "smooth", "ranking", "relative_normal")
    # these two change how the ranking term is computed, not which terms exist
    assert active_terms(LossConfig(drr_random_sampling=True)) == active_terms(LossConfig())
    assert active_terms(LossConfig(old_ranking_loss=True)) == active_terms(LossConfig())


# --- behaviour ------------------------------------------------------------------------------------


def test_total_is_the_weighted_sum_of_the_active_terms_and_every_term_is_reported():
    batch = _batch(requires_grad=True)
    config = cfg(geometry_weight=0.1)  # the released configs' geometry weight
    out = _run(batch, config)
    assert set(out.terms) == set(TERMS)
    assert all(torch.isfinite(v) and v.dim() == 0 for v in out.terms.values())
    assert all(out.terms[t] > 0 for t in TERMS)  # smoothness is monitored although V3 does not train it
    expected = sum(getattr(config, f"{t}_weight") * out.terms[t] for t in TERMS if out.active[t])
    torch.testing.assert_close(out.total, expected)
    assert out.self_discovered_mask.shape == (B, 1, H, W) and not out.self_discovered_mask.requires_grad
    assert 0 <= out.self_discovered_mask.min() and out.self_discovered_mask.max() <= 1
    assert not out.terms["smooth"].requires_grad and out.terms["normal"].requires_grad
    quiet = _run(batch, cfg(monitor_inactive_terms=False))
    assert quiet.terms["smooth"] == 0
    torch.testing.assert_close(quiet.total, _run(batch, cfg()).total)


def test_each_ablation_switch_changes_exactly_what_it_should():
    batch = _batch()
    base = _run(batch, cfg())

    def changed(config):
        out = _run(batch, config)
        return out, {t for t in TERMS if not torch.equal(out.terms[t], base.terms[t])}

    out, diff = changed(cfg(drr_random_sampling=True))
    assert diff == {"ranking"}
    out, diff = changed(cfg(old_ranking_loss=True))
    assert diff == {"ranking"}
    for config, dropped, added in [
        (cfg(drr=False), {"ranking"}, set()),
        (cfg(lsr=False), {"normal", "relative_normal"}, {"smooth"}),
        (cfg(lsr_smoothness_instead_of_normal=True), {"normal"}, {"smooth"}),
        (cfg(mode="v1"), {"normal", "ranking", "relative_normal"}, {"smooth"}),
    ]:
        out, diff = changed(config)
        assert diff == set()  # every term has the same value (same samples); only the sum differs
        expected = base.total - sum(0.1 * base.terms[t] for t in dropped) + sum(0.1 * base.terms[t] for t in added)
        torch.testing.assert_close(out.total, expected)
    # the photometric switches change L_P (and L_G where the pixel set changes), nothing else: M_s,
    # and so the dynamic-focused ranking pairs, depend on none of them
    for config, expect in [
        (cfg(use_mask_weighting=False), {"photo"}),
        (cfg(use_automask=False), {"photo", "geometry"}),
        (cfg(use_min_reprojection=False), {"photo", "geometry"}),
    ]:
        out, diff = changed(config)
        assert diff == expect
        assert torch.equal(out.self_discovered_mask, base.self_discovered_mask)


def test_v1_needs_no_pseudo_depth_and_v3_says_it_does():
    batch = _batch()
    out = _run(batch, cfg(mode="v1"), pseudo_depth_tgt=None)
    assert out.active["smooth"] and out.terms["normal"] == 0 and torch.isfinite(out.total)
    with pytest.raises(ValueError, match="pseudo_depth_tgt is required.*normal, ranking, relative_normal"):
        _run(batch, cfg(), pseudo_depth_tgt=None)
    with pytest.raises(ValueError, match="ranking"):
        _run(batch, cfg(lsr=False), pseudo_depth_tgt=None)


def test_reproducible_from_the_generator():
    batch = _batch()
    a, b, c = _run(batch, cfg(), seed=1), _run(batch, cfg(), seed=1), _run(batch, cfg(), seed=2)
    assert all(torch.equal(a.terms[t], b.terms[t]) for t in TERMS)
    assert not torch.equal(a.terms["ranking"], c.terms["ranking"]) and not torch.equal(a.terms["relative_normal"], c.terms["relative_normal"])
    assert torch.equal(a.terms["photo"], c.terms["photo"])  # no randomness in L_P


def test_mean_normalised_ranking_ignores_the_networks_depth_scale():
    batch = _batch()

    def ranking(c, factor):
        return _run(batch, c, seed=3, depth_tgt=batch["depth_tgt"] * factor, depth_refs=[d * factor for d in batch["depth_refs"]]).terms["ranking"]

    # random sampling: scaling depth (not the poses) changes the warps, hence M_s and DRR's sample
    raw1, raw10 = ranking(cfg(drr_random_sampling=True), 1.0), ranking(cfg(drr_random_sampling=True), 10.0)
    assert abs(raw10 - raw1) > 0.5  # the paper's form: the depth scale alone changes L_R
    c = cfg(ranking_depth_normalisation="mean", drr_random_sampling=True)
    torch.testing.assert_close(ranking(c, 1.0), ranking(c, 10.0))
    with pytest.raises(ValueError, match="ranking_depth_normalisation"):
        LossConfig(ranking_depth_normalisation="median")


def test_multi_scale_depth_is_upsampled_and_averaged():
    batch = _batch()
    half = lambda d: torch.nn.functional.avg_pool2d(d, 2)  # noqa: E731
    multi = dict(depth_tgt=[batch["depth_tgt"], half(batch["depth_tgt"])], depth_refs=[[d, half(d)] for d in batch["depth_refs"]])
    one = _run(batch, cfg(), **multi)
    torch.testing.assert_close(one.total, _run(batch, cfg()).total)  # default: full resolution only
    two = _run(batch, cfg(num_scales=2), **multi)
    assert not torch.equal(two.terms["photo"], one.terms["photo"])
    assert torch.equal(two.terms["normal"], one.terms["normal"])  # regularisers use full resolution
    with pytest.raises(ValueError, match="num_scales = 3"):
        _run(batch, cfg(num_scales=3), **multi)


@pytest.mark.parametrize(
    "override, match",
    [
        (lambda b: {"tgt": b["tgt"][:, :1]}, "tgt must be"),
        (lambda b: {"refs": []}, "at least one reference"),
        (lambda b: {"refs": [b["refs"][0], b["refs"][1][..., :-1]]}, r"refs\[1\]"),
        (lambda b: {"K": torch.eye(4)}, "K must be"),
        (lambda b: {"depth_refs": b["depth_refs"][:1]}, "one entry per reference"),
        (lambda b: {"T_tgt_ref": [torch.eye(4)] * R}, r"T_tgt_ref\[0\]"),
        (lambda b: {"depth_tgt": b["depth_tgt"][..., :-2]}, "full resolution"),
        (lambda b: {"pseudo_depth_tgt": b["pseudo"][:, :, :-1]}, "pseudo_depth_tgt must be"),
    ],
)
def test_bad_inputs_are_clear_value_errors(override, match):
    batch = _batch()
    with pytest.raises(ValueError, match=match):
        _run(batch, cfg(), **override(batch))


def test_gradients_are_finite_and_nan_is_not_hidden():
    batch = _batch(requires_grad=True)
    out = _run(batch, cfg())
    out.total.backward()
    for t in [batch["depth_tgt"], *batch["depth_refs"], *batch["vecs"]]:
        assert torch.isfinite(t.grad).all() and t.grad.abs().sum() > 0
    bad = _batch()
    bad["depth_tgt"] = bad["depth_tgt"].clone()
    bad["depth_tgt"][0, 0, 3, 3] = float("nan")
    assert torch.isnan(_run(bad, cfg()).total)
    # a hole in the pseudo-depth is not an error: those pixels are left out
    holes = _batch()
    holes["pseudo"][:, :, :4] = 0.0
    assert torch.isfinite(_run(holes, cfg()).total)


def test_gradcheck_of_the_whole_objective():
    batch = _batch(dtype=torch.float64, requires_grad=True)
    small = {k: v for k, v in batch.items()}
    # M_s weighting is a detached weight and dynamic-focused pairs follow M_s, so finite differences
    # would see them move; the random-pairs ablation keeps the sampled pairs fixed
    config = cfg(use_mask_weighting=False, drr_random_sampling=True, ern_num_anchors=50)

    def fn(depth_tgt, depth_ref0, depth_ref1, vec0, vec1):
        b = dict(small, depth_tgt=depth_tgt, depth_refs=[depth_ref0, depth_ref1], vecs=[vec0, vec1])
        return _run(b, config).total

    inputs = (batch["depth_tgt"], *batch["depth_refs"], *batch["vecs"])
    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-5, fast_mode=True)


# --- real data ------------------------------------------------------------------------------------

SEVEN_SCENES = "7scenes_redkitchen_0-499"
W_SMALL, H_SMALL = 80, 60
# the RGB camera of this excerpt (conventions.md): depth pixel p is seen at RGB pixel
# c + 0.91 (p - c) + (-7, -1), i.e. f = 0.91 * 585 = 532 px and principal point (313, 239)
K_RGB = np.array([[532.0, 0.0, 313.0], [0.0, 532.0, 239.0], [0.0, 0.0, 1.0]])


def _lines(path: Path):
    return [line.split() for line in path.read_text().splitlines() if line.strip() and not line.startswith("#")]


def _load_frame(root: Path, index: int):
    import cv2

    ts, rgb_path = _lines(root / "rgb.txt")[index]
    depth_path = _lines(root / "depth.txt")[index][1]
    gt = {row[0]: np.array(row[1:], dtype=float) for row in _lines(root / "groundtruth.txt")}[ts]
    T_world_cam = np.eye(4)
    T_world_cam[:3, :3] = Rotation.from_quat(gt[3:]).as_matrix()
    T_world_cam[:3, 3] = gt[:3]
    img = cv2.imread(str(root / rgb_path))[:, :, ::-1].astype(np.float32) / 255
    depth = cv2.imread(str(root / depth_path), cv2.IMREAD_UNCHANGED).astype(np.float32)
    depth[depth >= 65535] = 0
    depth /= 1000.0  # millimetres
    # register the depth to the RGB image (RGB pixel q sees depth pixel c + (q - c_rgb) / 0.91)
    qu, qv = np.meshgrid(np.arange(640, dtype=np.float32), np.arange(480, dtype=np.float32))
    depth = cv2.remap(depth, 320 + (qu - 313) / 0.91, 240 + (qv - 239) / 0.91, cv2.INTER_NEAREST, borderValue=0)
    img = cv2.resize(img, (W_SMALL, H_SMALL), interpolation=cv2.INTER_AREA)
    depth = cv2.resize(depth, (W_SMALL, H_SMALL), interpolation=cv2.INTER_NEAREST)
    return torch.from_numpy(img.copy()).permute(2, 0, 1)[None], torch.from_numpy(depth)[None, None], T_world_cam


@pytest.fixture(autouse=True)
def one_thread():
    # tiny tensors: one thread avoids sync overhead on the shared 2-core machine
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.mark.slow
def test_photometric_loss_goes_down_on_real_frames(shared_data):
    root = shared_data / SEVEN_SCENES
    tgt, gt_depth, T_world_tgt = _load_frame(root, 110)
    ref, _, T_world_ref = _load_frame(root, 100)  # ~9 cm apart: enough parallax at 80 x 60
    K_small = g.scale_intrinsics(torch.tensor(K_RGB, dtype=torch.float32), W_SMALL / 640, H_SMALL / 480)[None]
    T_ref_tgt = torch.tensor(np.linalg.inv(T_world_ref) @ T_world_tgt, dtype=torch.float32)[None]
    # GT depth after an unknown scale and shift stands in for the pseudo-depth (0 = no reading)
    pseudo = torch.where(gt_depth > 0, 0.4 * gt_depth + 0.3, torch.zeros_like(gt_depth))
    log_depth = [torch.full((1, 1, H_SMALL, W_SMALL), float(np.log(1.5)), requires_grad=True) for _ in range(2)]
    opt = torch.optim.Adam(log_depth, lr=0.05)
    gen = torch.Generator().manual_seed(0)
    history = []
    for _ in range(50):
        out = compute_objective(
            tgt, [ref], K_small, log_depth[0].exp(), [log_depth[1].exp()], [T_ref_tgt], [g.invert_pose(T_ref_tgt)],
            pseudo, LossConfig(ern_num_anchors=2000), gen,
        )
        assert torch.isfinite(out.total)
        opt.zero_grad()
        out.total.backward()
        opt.step()
        history.append({k: float(v.detach()) for k, v in out.terms.items()})
    assert history[-1]["photo"] < 0.6 * history[0]["photo"]
    assert history[-1]["ranking"] < 0.8 * history[0]["ranking"]  # the teacher's ordering is picked up
    # and the depth it found is closer to the truth (after median scaling) than the flat start
    d, m = log_depth[0].exp().detach(), gt_depth > 0
    scaled = d[m] * gt_depth[m].median() / d[m].median()
    abs_rel = ((scaled - gt_depth[m]).abs() / gt_depth[m]).mean()
    flat_abs_rel = ((gt_depth[m].median() - gt_depth[m]).abs() / gt_depth[m]).mean()
    assert abs_rel < 0.9 * flat_abs_rel
