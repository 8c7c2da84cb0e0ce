"""Camera geometry shared by training and the VO loop: back-projection, rigid motion, projection,
differentiable inverse warping, pose vectors and normals from depth.

Conventions (pinned by tests/depth/test_geometry.py):
- Pixel (u, v) = (column, row); integer coordinates are pixel *centres* (the convention of K).
- Sampling uses ``grid_sample(align_corners=True)`` with u_n = 2u/(W-1) - 1, which is exactly that
  convention. (Normalising by W-1 while sampling with align_corners=False is the classic off-by-half-
  pixel bug.)
- Camera frame: OpenCV, x right, y down, z forward; depth is z.
- ``T_a_b`` maps points from frame b to frame a: p_a = T_a_b @ p_b.
- Pose vectors are (tx, ty, tz, rx, ry, rz): translation then axis-angle (rotation vector), and
  ``pose_vec_to_mat(v)`` returns the 4x4 T it stands for.
- Shapes: images/depths are (B, C, H, W); K is (B, 3, 3) or (3, 3); T is (B, 4, 4) or (4, 4).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from scvo_base.intrinsics import scale_intrinsics  # noqa: F401  (re-exported: depth.geometry.scale_intrinsics)

_EPS = 1e-7


def _batched(m: torch.Tensor, batch: int, rows: int) -> torch.Tensor:
    if m.dim() == 2:
        m = m.unsqueeze(0)
    if m.shape[0] == 1 and batch > 1:
        m = m.expand(batch, -1, -1)
    if m.shape[-2:] != (rows, rows):
        raise ValueError(f"expected a ({rows}, {rows}) matrix per batch item, got shape {tuple(m.shape)}")
    return m


def pixel_grid(height: int, width: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """Homogeneous pixel coordinates (3, H*W): rows u, v, 1 (u varies fastest)."""
    v, u = torch.meshgrid(
        torch.arange(height, device=device, dtype=dtype),
        torch.arange(width, device=device, dtype=dtype),
        indexing="ij",
    )
    return torch.stack([u.reshape(-1), v.reshape(-1), torch.ones_like(u).reshape(-1)], 0)


def backproject(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Depth (B, 1, H, W) -> camera-frame points (B, 3, H, W): X = depth * K^-1 [u, v, 1]^T."""
    if depth.dim() != 4 or depth.shape[1] != 1:
        raise ValueError(f"depth must be (B, 1, H, W), got {tuple(depth.shape)}")
    b, _, h, w = depth.shape
    K = _batched(K.to(depth.dtype), b, 3)
    rays = torch.linalg.inv(K) @ pixel_grid(h, w, depth.device, depth.dtype)  # (B, 3, HW)
    return (rays * depth.reshape(b, 1, -1)).reshape(b, 3, h, w)


def transform_points(T: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Apply T (B, 4, 4) to points (B, 3, ...)."""
    b = points.shape[0]
    T = _batched(T.to(points.dtype), b, 4)
    flat = points.reshape(b, 3, -1)
    out = T[:, :3, :3] @ flat + T[:, :3, 3:]
    return out.reshape(points.shape)


def project(points: torch.Tensor, K: torch.Tensor, eps: float = 1e-3) -> tuple[torch.Tensor, torch.Tensor]:
    """Camera points (B, 3, H, W) -> pixel coordinates (B, 2, H, W) and depth z (B, 1, H, W).

    z is clamped to ``eps`` for the division only, so points behind the camera stay finite; the
    caller masks them with z > eps.
    """
    b = points.shape[0]
    K = _batched(K.to(points.dtype), b, 3)
    flat = points.reshape(b, 3, -1)
    cam = K @ flat
    z = flat[:, 2:3]
    pix = cam[:, :2] / z.clamp(min=eps)
    shape = points.shape[2:]
    return pix.reshape(b, 2, *shape), z.reshape(b, 1, *shape)


def pixels_to_grid(pix: torch.Tensor) -> torch.Tensor:
    """Pixel coordinates (B, 2, H, W) -> grid (B, H, W, 2) in [-1, 1] for align_corners=True."""
    h, w = pix.shape[-2:]
    u = 2.0 * pix[:, 0] / max(w - 1, 1) - 1.0
    v = 2.0 * pix[:, 1] / max(h - 1, 1) - 1.0
    return torch.stack([u, v], dim=-1)


def sample(x: torch.Tensor, grid: torch.Tensor, mode: str = "bilinear", padding_mode: str = "zeros") -> torch.Tensor:
    """Sample x (B, C, H', W') at grid (B, H, W, 2); the one place grid_sample is called."""
    return F.grid_sample(x, grid.to(x.dtype), mode=mode, padding_mode=padding_mode, align_corners=True)


@dataclass
class Reprojection:
    """Where the target's pixels land in the reference view."""

    grid: torch.Tensor  # (B, H, W, 2) sampling grid into the reference image
    pix: torch.Tensor  # (B, 2, H, W) pixel coordinates in the reference image
    depth_in_ref: torch.Tensor  # (B, 1, H, W) z of the target's points in the reference frame
    valid: torch.Tensor  # (B, 1, H, W) float: in front of the camera and inside the reference image


def reproject(
    depth_tgt: torch.Tensor, T_ref_tgt: torch.Tensor, K: torch.Tensor, K_ref: torch.Tensor | None = None
) -> Reprojection:
    """Back-project the target with its depth, move it by T_ref_tgt, project into the reference."""
    return reproject_points(backproject(depth_tgt, K), T_ref_tgt, K if K_ref is None else K_ref)


def reproject_points(points_tgt: torch.Tensor, T_ref_tgt: torch.Tensor, K_ref: torch.Tensor) -> Reprojection:
    """``reproject`` for already back-projected target points (B, 3, H, W), so callers that need the
    points for other terms too (normals, several references) back-project once."""
    pix, z = project(transform_points(T_ref_tgt, points_tgt), K_ref)
    h, w = points_tgt.shape[-2:]
    tol = 1e-3  # float32 rounding puts an exact border pixel at W-1+1e-6
    u, v = pix[:, 0:1], pix[:, 1:2]
    inside = (u >= -tol) & (u <= w - 1 + tol) & (v >= -tol) & (v <= h - 1 + tol) & (z > 1e-3)
    return Reprojection(pixels_to_grid(pix), pix, z, inside.to(points_tgt.dtype))


def inverse_warp(
    img_ref: torch.Tensor, depth_tgt: torch.Tensor, T_ref_tgt: torch.Tensor, K: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Synthesise the target view from the reference: returns (warped image, valid mask (B,1,H,W))."""
    r = reproject(depth_tgt, T_ref_tgt, K)
    return sample(img_ref, r.grid), r.valid


# --- poses -------------------------------------------------------------------------------------


def _skew(w: torch.Tensor) -> torch.Tensor:
    zero = torch.zeros_like(w[:, 0])
    return torch.stack(
        [zero, -w[:, 2], w[:, 1], w[:, 2], zero, -w[:, 0], -w[:, 1], w[:, 0], zero], dim=1
    ).reshape(-1, 3, 3)


def axis_angle_to_matrix(rotvec: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula, (B, 3) -> (B, 3, 3); smooth (Taylor series) near zero angle."""
    theta2 = (rotvec * rotvec).sum(-1, keepdim=True)  # (B, 1)
    small = theta2 < 1e-8
    theta2_safe = torch.where(small, torch.ones_like(theta2), theta2)
    theta = theta2_safe.sqrt()
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / theta2_safe)
    S = _skew(rotvec)
    eye = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device).expand_as(S)
    return eye + a[..., None] * S + b[..., None] * (S @ S)


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """Inverse of ``axis_angle_to_matrix`` for angles in [0, pi]; (B, 3, 3) -> (B, 3)."""
    cos = ((R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1.0, 1.0)
    theta = torch.acos(cos)
    vee = torch.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], -1)
    sin = torch.sin(theta)
    small = theta < 1e-4
    scale = torch.where(small, 0.5 + theta**2 / 12, theta / (2 * sin.clamp(min=1e-12)))
    out = vee * scale[:, None]
    # near pi, sin ~ 0: recover the axis from the symmetric part instead
    near_pi = theta > 3.14159265 - 1e-3
    if bool(near_pi.any()):
        Rs = R[near_pi]
        B = (Rs + Rs.transpose(1, 2)) / 2 - torch.eye(3, dtype=R.dtype, device=R.device) * cos[near_pi, None, None]
        B = B / (1 - cos[near_pi, None, None]).clamp(min=1e-12)
        col = B.diagonal(dim1=-2, dim2=-1).argmax(-1)
        axis = B[torch.arange(len(Rs)), :, col]
        axis = axis / axis.norm(dim=-1, keepdim=True).clamp(min=1e-12)
        sign = torch.sign((axis * vee[near_pi]).sum(-1, keepdim=True))
        sign = torch.where(sign == 0, torch.ones_like(sign), sign)
        out = out.clone()
        out[near_pi] = axis * sign * theta[near_pi, None]
    return out


def pose_vec_to_mat(vec: torch.Tensor) -> torch.Tensor:
    """(B, 6) = (t, axis-angle) -> (B, 4, 4) T with rotation R(axis-angle) and translation t."""
    if vec.dim() != 2 or vec.shape[1] != 6:
        raise ValueError(f"pose vector must be (B, 6), got {tuple(vec.shape)}")
    T = torch.zeros(vec.shape[0], 4, 4, dtype=vec.dtype, device=vec.device)
    T[:, :3, :3] = axis_angle_to_matrix(vec[:, 3:])
    T[:, :3, 3] = vec[:, :3]
    T[:, 3, 3] = 1
    return T


def mat_to_pose_vec(T: torch.Tensor) -> torch.Tensor:
    """(B, 4, 4) -> (B, 6) = (t, axis-angle); inverse of ``pose_vec_to_mat``."""
    return torch.cat([T[:, :3, 3], matrix_to_axis_angle(T[:, :3, :3])], dim=1)


def invert_pose(T: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid transforms (B, 4, 4) without a general matrix inverse."""
    R = T[..., :3, :3]
    t = T[..., :3, 3:]
    out = torch.zeros_like(T)
    out[..., :3, :3] = R.transpose(-1, -2)
    out[..., :3, 3:] = -R.transpose(-1, -2) @ t
    out[..., 3, 3] = 1
    return out


# --- normals -------------------------------------------------------------------------------------


def normals_from_points(points: torch.Tensor) -> torch.Tensor:
    """Unit normals (B, 3, H, W) from camera points (B, 3, H, W), oriented towards the camera.

    Cross product of the forward differences to the right and down neighbours (the last row/column
    reuse the previous difference), so a plane gives the same normal at every pixel.
    """
    dx = points[..., :, 1:] - points[..., :, :-1]
    dy = points[..., 1:, :] - points[..., :-1, :]
    dx = torch.cat([dx, dx[..., :, -1:]], dim=-1)
    dy = torch.cat([dy, dy[..., -1:, :]], dim=-2)
    n = torch.cross(dy, dx, dim=1)  # x right, y down: dy x dx points to -z, i.e. towards the camera
    # = n / max(|n|, eps); rsqrt of the summed squares is ~6x faster on CPU than Tensor.norm(dim=1)
    return n * torch.rsqrt((n * n).sum(dim=1, keepdim=True).clamp(min=_EPS * _EPS))


def depth_to_normals(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Unit surface normals (B, 3, H, W) of a depth map (B, 1, H, W) with intrinsics K."""
    return normals_from_points(backproject(depth, K))
