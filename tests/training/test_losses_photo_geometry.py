"""SC-Depth's view-synthesis terms on ray-cast scenes with known depth and motion.

The scene is a tilted textured plane plus optional boxes, rendered analytically (float64) at an
asymmetric K, so a perfect warp, a wrong pose, a moved object, an occluder and a camera-fixed object
are all known exactly.
"""

import torch
import torch.nn.functional as F
from scipy.spatial.transform import Rotation

from depth import geometry as g
from training.losses.photo_geometry import photo_geometry_losses, prepare_images

H, W = 48, 64
K = torch.tensor([[70.0, 0.0, 30.2], [0.0, 55.0, 25.7], [0.0, 0.0, 1.0]], dtype=torch.float64)


def pose(rotvec=(0, 0, 0), t=(0, 0, 0)):
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = torch.from_numpy(Rotation.from_rotvec(rotvec).as_matrix())
    T[:3, 3] = torch.tensor(t, dtype=torch.float64)
    return T


def render(T_world_cam, boxes=()):
    """Ray-cast plane z - 0.3 x = 6 (world) and axis-aligned boxes (lo, hi); texture is fixed to the
    surface (box-local for boxes, so a moved box carries its texture). Returns image (1,3,H,W) float32,
    depth (1,1,H,W) float32, label (1,1,H,W) (0 plane, i+1 box i)."""
    rays = torch.linalg.inv(K) @ g.pixel_grid(H, W, dtype=torch.float64)  # z = 1: the ray parameter is depth
    R, o = T_world_cam[:3, :3], T_world_cam[:3, 3:]
    d = R @ rays
    depth = (6 - o[2] + 0.3 * o[0]) / (d[2] - 0.3 * d[0])
    label = torch.zeros_like(depth)
    local = o + depth * d
    for i, (lo, hi) in enumerate(boxes):
        lo, hi = torch.tensor(lo, dtype=torch.float64)[:, None], torch.tensor(hi, dtype=torch.float64)[:, None]
        t1, t2 = (lo - o) / d, (hi - o) / d
        t_near, t_far = torch.minimum(t1, t2).amax(0), torch.maximum(t1, t2).amin(0)
        hit = (t_near <= t_far) & (t_near > 0) & (t_near < depth)
        depth = torch.where(hit, t_near, depth)
        label = torch.where(hit, torch.full_like(label, i + 1), label)
        local = torch.where(hit, o + t_near * d - lo, local)
    x, y, z = local
    tex = torch.stack([
        0.5 + 0.4 * torch.sin(7 * x + 2 * y),
        0.5 + 0.4 * torch.cos(6 * y - 3 * x + label),
        0.5 + 0.4 * torch.sin(5 * x * y + 2 * z),
    ])
    return tex.reshape(1, 3, H, W).float(), depth.reshape(1, 1, H, W).float(), label.reshape(1, 1, H, W)


def rel(T_world_a, T_world_b):
    """T_a_b as a float32 batch of one."""
    return (torch.linalg.inv(T_world_a) @ T_world_b).float()[None]


def losses(tgt, refs, depth_tgt, depth_refs, T_world_tgt, T_world_refs, **kw):
    automask = kw.pop("use_automask", True)
    images = prepare_images(tgt, refs, 0.15, 3, automask)
    return photo_geometry_losses(
        images, K.float()[None], depth_tgt, depth_refs,
        [rel(T, T_world_tgt) for T in T_world_refs], [rel(T_world_tgt, T) for T in T_world_refs], **kw,
    )


T_TGT = pose()
T_REF = pose((0.02, -0.04, 0.01), (0.15, -0.05, 0.1))


def test_perfect_warp_gives_near_zero_loss_and_wrong_pose_does_not():
    tgt, d_tgt, _ = render(T_TGT)
    ref, d_ref, _ = render(T_REF)
    good = losses(tgt, [ref], d_tgt, [d_ref], T_TGT, [T_REF], use_automask=False)
    assert good.inside_fraction > 0.7
    assert good.photo < 0.01 and good.geometry < 2e-3
    # the inverse motion (the classic direction bug) and a plain wrong translation must both cost more
    T_wrong = torch.linalg.inv(T_REF)
    bad = losses(tgt, [ref], d_tgt, [d_ref], T_TGT, [T_wrong], use_automask=False)
    assert bad.photo > 5 * good.photo and bad.geometry > 5 * good.geometry
    # a wrong depth too
    wrong_depth = losses(tgt, [ref], 1.3 * d_tgt, [d_ref], T_TGT, [T_REF], use_automask=False)
    assert wrong_depth.photo > 2 * good.photo and wrong_depth.geometry > 5 * good.geometry


def test_self_discovered_mask_is_low_exactly_where_the_object_moved():
    box = ((-0.5, -0.4, 2.0), (0.3, 0.3, 2.6))
    moved = ((-0.1, -0.4, 2.0), (0.7, 0.3, 2.6))  # 0.4 m to the right in the reference
    tgt, d_tgt, lab_tgt = render(T_TGT, [box])
    ref, d_ref, lab_ref = render(T_REF, [moved])
    out = losses(tgt, [ref], d_tgt, [d_ref], T_TGT, [T_REF])
    m_s = out.self_discovered_mask
    assert m_s.shape == (1, 1, H, W) and not m_s.requires_grad
    # inconsistent: the target sees the box where its point lands on the plane in the reference, or
    # the plane where it lands on the moved box. (Where the box's front face overlaps itself after the
    # sideways move, depth agrees: geometry cannot see a slide along a plane.)
    r = g.reproject(d_tgt, rel(T_REF, T_TGT), K.float()[None])
    lands_on_box = g.sample(lab_ref.float(), r.grid, mode="nearest") > 0
    inconsistent = ((lab_tgt > 0) ^ lands_on_box).float()
    seen = r.valid > 0.5
    core = (-F.max_pool2d(-inconsistent, 5, 1, 2) > 0.5) & seen  # eroded: well inside
    # away from any box boundary, in the target and (bilinear sampling mixes depths there) the reference
    near_ref = g.sample(F.max_pool2d((lab_ref > 0).float(), 5, 1, 2), r.grid, mode="nearest") > 0.5
    near = (F.max_pool2d(inconsistent, 7, 1, 3) > 0.5) | near_ref
    static = ~near & seen
    assert core.sum() > 100 and static.sum() > 500
    assert m_s[core].max() < 0.8 and m_s[core].mean() < 0.65
    assert m_s[static].min() > 0.98
    # and high where the box's front face overlaps itself: that part is consistent
    inner_ref = g.sample(-F.max_pool2d(-(lab_ref > 0).float(), 5, 1, 2), r.grid, mode="nearest") > 0.5
    inner_tgt = -F.max_pool2d(-(lab_tgt > 0).float(), 5, 1, 2) > 0.5
    overlap = inner_ref & inner_tgt & seen
    assert overlap.sum() > 30 and m_s[overlap].min() > 0.98


def test_auto_mask_ignores_identical_frames():
    tgt, d_tgt, _ = render(T_TGT)
    out = losses(tgt, [tgt.clone()], d_tgt, [d_tgt.clone()], T_TGT, [T_TGT])
    assert out.valid_fraction == 0 and out.photo == 0 and not out.kept_tgt.any()
    # without auto-masking every pixel counts (and the error is ~0)
    plain = losses(tgt, [tgt.clone()], d_tgt, [d_tgt.clone()], T_TGT, [T_TGT], use_automask=False)
    assert plain.valid_fraction == 1 and plain.photo < 1e-5
    # a real camera motion keeps most pixels
    ref, d_ref, _ = render(T_REF)
    assert losses(tgt, [ref], d_tgt, [d_ref], T_TGT, [T_REF]).valid_fraction > 0.5


def test_auto_mask_ignores_an_object_moving_with_the_camera():
    box = ((-0.4, -0.3, 1.5), (0.2, 0.3, 1.8))
    offset = T_REF[:3, 3].tolist()
    box_ref = tuple(tuple(c + o for c, o in zip(corner, offset)) for corner in box)
    T_ref = pose((0, 0, 0), offset)  # pure translation: the box is fixed in the camera frame
    tgt, d_tgt, lab_tgt = render(T_TGT, [box])
    ref, d_ref, lab_ref = render(T_ref, [box_ref])
    assert torch.equal(lab_tgt, lab_ref)
    out = losses(tgt, [ref], d_tgt, [d_ref], T_TGT, [T_ref])
    box_core = -F.max_pool2d(-(lab_tgt > 0).float(), 5, 1, 2) > 0.5
    assert box_core.sum() > 50
    assert not out.kept_tgt[box_core].any()  # the camera-fixed box is ignored ...
    background = (F.max_pool2d((lab_tgt > 0).float(), 7, 1, 3) < 0.5) & out.kept_tgt
    assert background.float().sum() > 0.3 * H * W  # ... the moving background is not


def test_min_reprojection_takes_the_unoccluded_reference():
    T_ref2 = pose((-0.01, 0.03, 0.0), (-0.12, 0.04, -0.05))
    occluder = ((0.0, -0.3, 0.8), (0.4, 0.3, 1.0))  # only in the first reference, near its camera
    tgt, d_tgt, _ = render(T_TGT)
    ref1, d_ref1, lab1 = render(T_REF, [occluder])
    ref2, d_ref2, _ = render(T_ref2)
    assert (lab1 > 0).float().mean() > 0.05
    args = (tgt, [ref1, ref2], d_tgt, [d_ref1, d_ref2], T_TGT, [T_REF, T_ref2])
    with_min = losses(*args, use_automask=False)
    without = losses(*args, use_automask=False, use_min_reprojection=False)
    # target pixels hidden by the occluder in reference 1 but seen in reference 2
    r1 = g.reproject(d_tgt, rel(T_REF, T_TGT), K.float()[None])
    r2 = g.reproject(d_tgt, rel(T_ref2, T_TGT), K.float()[None])
    hidden = (g.sample(lab1.float(), r1.grid, mode="nearest") > 0) & (r2.valid > 0.5)
    hidden = -F.max_pool2d(-hidden.float(), 3, 1, 1) > 0.5
    assert hidden.sum() > 30
    assert with_min.error_tgt[hidden].mean() < 0.02
    assert without.error_tgt[hidden].mean() > 5 * with_min.error_tgt[hidden].mean()
    assert with_min.photo < without.photo and with_min.geometry < without.geometry


def test_gradients_are_finite_and_gradcheck_through_the_warp():
    h, w = 6, 7
    Ks = torch.tensor([[6.0, 0, 3.2], [0, 5.0, 2.6], [0, 0, 1]], dtype=torch.float64)[None]
    gen = torch.Generator().manual_seed(0)
    tgt = torch.rand(1, 3, h, w, generator=gen, dtype=torch.float64)
    ref = torch.rand(1, 3, h, w, generator=gen, dtype=torch.float64)
    d_tgt = (torch.rand(1, 1, h, w, generator=gen, dtype=torch.float64) + 2).requires_grad_()
    d_ref = (torch.rand(1, 1, h, w, generator=gen, dtype=torch.float64) + 2).requires_grad_()
    vec = torch.tensor([[0.02, -0.01, 0.01, 0.01, -0.02, 0.01]], dtype=torch.float64, requires_grad=True)
    images = prepare_images(tgt, [ref], 0.15, 3, False)

    def fn(d_tgt, d_ref, vec):
        T = g.pose_vec_to_mat(vec)
        # M_s weighting is detached on purpose (a weight, not a target), which finite differences see
        out = photo_geometry_losses(images, Ks, d_tgt, [d_ref], [T], [g.invert_pose(T)], use_mask_weighting=False)
        return out.photo, out.geometry

    assert torch.autograd.gradcheck(fn, (d_tgt, d_ref, vec), eps=1e-6, atol=1e-5)
    photo, geom = fn(d_tgt, d_ref, vec)
    (photo + geom).backward()
    for t in (d_tgt, d_ref, vec):
        assert torch.isfinite(t.grad).all() and t.grad.abs().sum() > 0


def test_nan_depth_is_not_hidden():
    tgt, d_tgt, _ = render(T_TGT)
    ref, d_ref, _ = render(T_REF)
    d_bad = d_tgt.clone()
    d_bad[0, 0, 10, 10] = float("nan")
    out = losses(tgt, [ref], d_bad, [d_ref], T_TGT, [T_REF])
    assert torch.isnan(out.photo) or torch.isnan(out.geometry)
