"""Keyframe pose graph over GTSAM: SE(3) for RGB-D, Sim(3) where monocular scale can drift.

Variables are keyframe poses T_world_kf (camera-to-world, `depth.geometry` convention: T_a_b maps
points of b into a). In Sim(3) mode a keyframe is S_world_kf = gtsam ``Similarity3(R, t, s)``,
which maps a point p of the keyframe (in its own depth units) to s·(R·p + t) in the world; its
camera centre is s·t and its rigid pose is [R | s·t].

Edges are relative measurements T_i_j with a 6x6 information in GTSAM Pose3 tangent order
(rotation, translation), right perturbation (what the aligner's ``AlignResult`` carries). In Sim(3)
mode an edge also carries ``scale_i_j``: a point of keyframe j, in j's depth units, times
``scale_i_j`` is in i's units; T_i_j's translation is in i's units (as the aligner measured it with
keyframe i's depth). The 6x6 information is extended to 7x7 (tangent [rotation, translation,
log-scale]) with a scale information from the config.

Updates are incremental (iSAM2), so per-keyframe cost stays flat; ``optimize_full`` runs batch
Levenberg-Marquardt over every factor at the end and re-seeds iSAM2 from its result.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Literal, NamedTuple

import gtsam
import numpy as np

Kernel = Literal["none", "huber", "cauchy", "geman_mcclure", "dcs", "tukey"]
EdgeKind = Literal["odometry", "covisibility", "loop"]
_EDGE_KINDS = ("odometry", "covisibility", "loop")


@dataclasses.dataclass
class PoseGraphConfig:
    use_sim3: bool = False  # Sim(3) keyframes (monocular: scale drifts) instead of SE(3)
    # Robust kernels act on the whitened (Mahalanobis) error, so parameters are in sigmas.
    odometry_kernel: Kernel = "huber"  # odometry and covisibility edges
    odometry_kernel_param: float = 3.0
    loop_kernel: Kernel = "cauchy"  # loop closures: the one edge type that can be grossly wrong
    # Loop edges pass a strict alignment check before they are added (vo.keyframing); a Cauchy kernel
    # at 3 sigma then mostly ignores the very drift they should correct (measured on the synthetic
    # loop with depth-scale drift of tests/vo/test_pipeline.py, in-sample: ATE 6.6 cm without loops,
    # 5.9 cm at 3 sigma, 3.0 cm at 10 sigma, 3.0 cm without kernel).
    loop_kernel_param: float = 10.0
    # Prior pinning the first keyframe (the gauge): tiny sigmas.
    prior_rot_sigma: float = 1e-4  # rad
    prior_trans_sigma: float = 1e-4  # map units
    prior_scale_sigma: float = 1e-4  # log-scale (Sim(3) only)
    # Sim(3): sigma of log(scale_i_j) when the caller gives no scale information for an edge.
    odometry_scale_sigma: float = 0.05
    loop_scale_sigma: float = 0.02
    # iSAM2
    relinearize_threshold: float = 0.01  # tangent-space step above which a variable is relinearised
    relinearize_skip: int = 1  # check for relinearisation every N updates
    # A loop closure can move the whole trajectory far from its linearisation point: iterate iSAM2
    # (at most this many extra steps) until no variable's linear step exceeds the threshold.
    loop_max_extra_updates: int = 10
    # final batch Levenberg-Marquardt
    lm_max_iterations: int = 100
    lm_relative_error_tol: float = 1e-7
    # frames between keyframes blended between both keyframes' optimised poses at the end of a run
    # (``blend_between_keyframes``) instead of following their own keyframe alone
    blend_frames: bool = True


class GraphEdge(NamedTuple):
    i: int
    j: int
    kind: str  # "odometry" | "covisibility" | "loop"


def _key(kf_id: int) -> int:
    return gtsam.symbol("k", int(kf_id))


def _check_rigid(T: np.ndarray, what: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"{what}: expected a finite (4, 4) rigid transform, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
        raise ValueError(f"{what}: the rotation block is not orthonormal with det +1")
    return T


def _check_information(info: np.ndarray, dim: int, what: str) -> np.ndarray:
    info = np.asarray(info, dtype=np.float64)
    if info.shape != (dim, dim) or not np.all(np.isfinite(info)):
        raise ValueError(f"{what}: expected a finite ({dim}, {dim}) information matrix, got shape {info.shape}")
    info = 0.5 * (info + info.T)
    if np.linalg.eigvalsh(info).min() <= 0:
        raise ValueError(f"{what}: information matrix is not positive definite")
    return info


def _robust(kernel: str, param: float, base):
    if kernel == "none":
        return base
    m = gtsam.noiseModel.mEstimator
    factory = {
        "huber": m.Huber,
        "cauchy": m.Cauchy,
        "geman_mcclure": m.GemanMcClure,
        "dcs": m.DCS,
        "tukey": m.Tukey,
    }.get(kernel)
    if factory is None:
        raise ValueError(f"unknown robust kernel {kernel!r} (expected one of none, huber, cauchy, geman_mcclure, dcs, tukey)")
    return gtsam.noiseModel.Robust.Create(factory.Create(float(param)), base)


def _pose3(T: np.ndarray) -> gtsam.Pose3:
    return gtsam.Pose3(gtsam.Rot3(T[:3, :3]), T[:3, 3].copy())


def _sim3(T_rigid: np.ndarray, scale: float) -> gtsam.Similarity3:
    """The Similarity3 whose rotation is T's, camera centre T's translation and scale ``scale``."""
    return gtsam.Similarity3(gtsam.Rot3(T_rigid[:3, :3]), T_rigid[:3, 3] / scale, float(scale))


class PoseGraph:
    """Incremental keyframe pose graph. Call ``add_keyframe``/``add_edge`` then ``update()``."""

    def __init__(self, cfg: PoseGraphConfig | None = None):
        self.cfg = cfg or PoseGraphConfig()
        if self.cfg.relinearize_skip < 1:
            raise ValueError(f"relinearize_skip must be >= 1, got {self.cfg.relinearize_skip}")
        for name in (self.cfg.odometry_kernel, self.cfg.loop_kernel):
            _robust(name, 1.0, gtsam.noiseModel.Unit.Create(1))  # fail now on a bad kernel name
        self._isam = self._new_isam()
        self._graph = gtsam.NonlinearFactorGraph()  # every factor, for optimize_full
        self._pending_factors = gtsam.NonlinearFactorGraph()
        self._pending_values: dict[int, object] = {}  # kf_id -> initial gtsam value, not yet in iSAM2
        self._pending_has_loop = False
        self._in_isam: set[int] = set()
        self._initial: dict[int, object] = {}
        self._order: list[int] = []  # keyframe ids in insertion order
        self._estimate = None  # cached gtsam.Values of everything in iSAM2
        self.edges: list[GraphEdge] = []
        # odometry measurements {(i, j): (T_i_j, scale_i_j)}: frames between keyframes i and j are
        # blended between both at the end of a run (``blend_between_keyframes``)
        self.odometry: dict[tuple[int, int], tuple[np.ndarray, float]] = {}

    # --- building -------------------------------------------------------------------------------

    def _new_isam(self) -> gtsam.ISAM2:
        p = gtsam.ISAM2Params()
        p.setRelinearizeThreshold(self.cfg.relinearize_threshold)
        p.relinearizeSkip = self.cfg.relinearize_skip
        return gtsam.ISAM2(p)

    def __contains__(self, kf_id: int) -> bool:
        return int(kf_id) in self._initial

    def __len__(self) -> int:
        return len(self._order)

    def add_keyframe(self, kf_id: int, T_world_kf_initial: np.ndarray, scale: float = 1.0) -> None:
        """Add a keyframe with its initial pose (and, in Sim(3), its initial scale: world units per
        keyframe depth unit). The first keyframe gets a strong prior that fixes the gauge."""
        kf_id = int(kf_id)
        if kf_id in self._initial:
            raise ValueError(f"keyframe {kf_id} is already in the pose graph")
        T = _check_rigid(T_world_kf_initial, f"keyframe {kf_id} initial pose")
        if not self.cfg.use_sim3 and scale != 1.0:
            raise ValueError(f"keyframe {kf_id}: scale {scale} given but the graph is SE(3) (use_sim3=False)")
        if not (np.isfinite(scale) and scale > 0):
            raise ValueError(f"keyframe {kf_id}: scale must be a positive number, got {scale}")
        value = _sim3(T, scale) if self.cfg.use_sim3 else _pose3(T)
        self._initial[kf_id] = value
        self._pending_values[kf_id] = value
        self._order.append(kf_id)
        if len(self._order) == 1:
            c = self.cfg
            sigmas = [c.prior_rot_sigma] * 3 + [c.prior_trans_sigma] * 3
            if self.cfg.use_sim3:
                sigmas.append(c.prior_scale_sigma)
                factor = gtsam.PriorFactorSimilarity3(_key(kf_id), value, gtsam.noiseModel.Diagonal.Sigmas(np.array(sigmas)))
            else:
                factor = gtsam.PriorFactorPose3(_key(kf_id), value, gtsam.noiseModel.Diagonal.Sigmas(np.array(sigmas)))
            self._add_factor(factor)

    def add_odometry(self, i: int, j: int, T_i_j: np.ndarray, information: np.ndarray, scale_i_j: float = 1.0) -> None:
        self.add_edge(i, j, T_i_j, information, kind="odometry", scale_i_j=scale_i_j)

    def add_edge(
        self,
        i: int,
        j: int,
        T_i_j: np.ndarray,
        information: np.ndarray,
        kind: EdgeKind = "odometry",
        scale_i_j: float = 1.0,
        scale_information: float | None = None,
    ) -> None:
        """Relative measurement T_i_j (maps points of keyframe j into keyframe i).

        ``information``: 6x6 in Pose3 tangent order (rotation, translation); in Sim(3) mode a 7x7
        (rotation, translation, log-scale) is accepted too, else the 6x6 is extended with
        ``scale_information`` (1/sigma² of log(scale_i_j); default from the config by ``kind``).
        Loop edges get the loop robust kernel, the others the odometry kernel.
        """
        i, j = int(i), int(j)
        if kind not in _EDGE_KINDS:
            raise ValueError(f"edge kind must be one of {', '.join(_EDGE_KINDS)}, got {kind!r}")
        for k in (i, j):
            if k not in self._initial:
                raise ValueError(f"{kind} edge {i}->{j}: keyframe {k} is not in the pose graph (add_keyframe first)")
        if i == j:
            raise ValueError(f"{kind} edge {i}->{j}: an edge needs two different keyframes")
        T = _check_rigid(T_i_j, f"{kind} edge {i}->{j} T_i_j")
        info = np.asarray(information, dtype=np.float64)
        c = self.cfg
        if self.cfg.use_sim3:
            if not (np.isfinite(scale_i_j) and scale_i_j > 0):
                raise ValueError(f"{kind} edge {i}->{j}: scale_i_j must be a positive number, got {scale_i_j}")
            if info.shape == (6, 6):
                info6 = _check_information(info, 6, f"{kind} edge {i}->{j}")
                if scale_information is None:
                    sigma = c.loop_scale_sigma if kind == "loop" else c.odometry_scale_sigma
                    scale_information = 1.0 / sigma**2
                info = np.zeros((7, 7))
                info[:6, :6] = info6
                info[6, 6] = float(scale_information)
            info = _check_information(info, 7, f"{kind} edge {i}->{j}")
            measured = gtsam.Similarity3(gtsam.Rot3(T[:3, :3]), T[:3, 3] / scale_i_j, float(scale_i_j))
        else:
            if scale_i_j != 1.0:
                raise ValueError(f"{kind} edge {i}->{j}: scale_i_j {scale_i_j} given but the graph is SE(3) (use_sim3=False)")
            info = _check_information(info, 6, f"{kind} edge {i}->{j}")
            measured = _pose3(T)
        base = gtsam.noiseModel.Gaussian.Information(info)
        if kind == "loop":
            noise = _robust(c.loop_kernel, c.loop_kernel_param, base)
        else:
            noise = _robust(c.odometry_kernel, c.odometry_kernel_param, base)
        factory = gtsam.BetweenFactorSimilarity3 if self.cfg.use_sim3 else gtsam.BetweenFactorPose3
        self._add_factor(factory(_key(i), _key(j), measured, noise))
        self.edges.append(GraphEdge(i, j, kind))
        if kind == "odometry":
            self.odometry[(i, j)] = (T.copy(), float(scale_i_j))
        self._pending_has_loop |= kind == "loop"

    def _add_factor(self, factor) -> None:
        self._graph.add(factor)
        self._pending_factors.add(factor)

    # --- solving --------------------------------------------------------------------------------

    def update(self) -> None:
        """One incremental iSAM2 step over what was added since the last call (cheap)."""
        if self._pending_factors.size() == 0:
            return
        # iSAM2 only accepts new variables that a new factor touches; the others stay pending
        keys_in_factors = set(self._pending_factors.keyVector())
        new_ids = [k for k in self._pending_values if _key(k) in keys_in_factors]
        values = gtsam.Values()
        for kf_id in new_ids:
            values.insert(_key(kf_id), self._pending_values[kf_id])
        self._isam.update(self._pending_factors, values)
        if self._pending_has_loop:
            for _ in range(self.cfg.loop_max_extra_updates):
                self._isam.update()
                step = self._isam.getDelta().vector()
                if step.size == 0 or np.abs(step).max() < self.cfg.relinearize_threshold:
                    break
        for kf_id in new_ids:
            del self._pending_values[kf_id]
            self._in_isam.add(kf_id)
        self._pending_factors = gtsam.NonlinearFactorGraph()
        self._pending_has_loop = False
        self._estimate = None

    def _current_values(self) -> gtsam.Values:
        values = gtsam.Values(self._values_in_isam())
        for kf_id, value in self._pending_values.items():
            values.insert(_key(kf_id), value)
        return values

    def _values_in_isam(self) -> gtsam.Values:
        if self._estimate is None:
            self._estimate = self._isam.calculateEstimate()
        return self._estimate

    def optimize_full(self) -> None:
        """Batch Levenberg-Marquardt over all factors from the current estimate, then re-seed
        iSAM2 with the result (later updates continue from the optimum)."""
        self.update()
        if self._graph.size() == 0:
            return
        values = self._current_values()
        # keyframes no factor touches cannot be solved for; keep them out (they stay pending)
        used = set(self._graph.keyVector())
        for kf_id in self._order:
            if _key(kf_id) not in used and values.exists(_key(kf_id)):
                values.erase(_key(kf_id))
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(self.cfg.lm_max_iterations)
        params.setRelativeErrorTol(self.cfg.lm_relative_error_tol)
        result = gtsam.LevenbergMarquardtOptimizer(self._graph, values, params).optimize()
        self._isam = self._new_isam()
        self._isam.update(self._graph, result)
        for kf_id in self._order:
            if _key(kf_id) in used:
                self._pending_values.pop(kf_id, None)
                self._in_isam.add(kf_id)
        self._pending_factors = gtsam.NonlinearFactorGraph()
        self._pending_has_loop = False
        self._estimate = None

    def error(self) -> float:
        """Total (robust) factor-graph error at the current estimate."""
        return float(self._graph.error(self._current_values()))

    # --- reading --------------------------------------------------------------------------------

    def _value(self, kf_id: int):
        kf_id = int(kf_id)
        if kf_id not in self._initial:
            raise KeyError(f"keyframe {kf_id} is not in the pose graph")
        if kf_id in self._pending_values:
            return self._pending_values[kf_id]
        if self._estimate is not None:
            est = self._estimate
            return est.atSimilarity3(_key(kf_id)) if self.cfg.use_sim3 else est.atPose3(_key(kf_id))
        # one variable: cheap, unlike a full calculateEstimate
        if self.cfg.use_sim3:
            return self._isam.calculateEstimateSimilarity3(_key(kf_id))
        return self._isam.calculateEstimatePose3(_key(kf_id))

    def T_world(self, kf_id: int) -> np.ndarray:
        """Current rigid pose T_world_kf (4, 4) (in Sim(3): rotation R, camera centre s·t)."""
        return _rigid(self._value(kf_id), self.cfg.use_sim3)

    def scale(self, kf_id: int) -> float:
        """World units per keyframe depth unit (1 in SE(3) mode)."""
        return float(self._value(kf_id).scale()) if self.cfg.use_sim3 else 1.0

    def all_poses(self) -> dict[int, np.ndarray]:
        """{kf_id: T_world_kf} for every keyframe, in insertion order."""
        values = self._values_in_isam() if self._in_isam else None
        out = {}
        for kf_id in self._order:
            if kf_id in self._pending_values or values is None:
                v = self._pending_values[kf_id]
            else:
                key = _key(kf_id)
                v = values.atSimilarity3(key) if self.cfg.use_sim3 else values.atPose3(key)
            out[kf_id] = _rigid(v, self.cfg.use_sim3)
        return out

    def all_scales(self) -> dict[int, float]:
        return {kf_id: self.scale(kf_id) for kf_id in self._order}

    def marginal_covariance(self, kf_id: int) -> np.ndarray:
        """Marginal covariance of a keyframe in its tangent space (6x6, or 7x7 in Sim(3))."""
        kf_id = int(kf_id)
        if kf_id not in self._in_isam:
            raise KeyError(f"keyframe {kf_id} has not been optimised yet (call update() after adding an edge)")
        return np.asarray(self._isam.marginalCovariance(_key(kf_id)))


def _rigid(value, is_sim3: bool) -> np.ndarray:
    T = np.eye(4)
    if is_sim3:
        T[:3, :3] = value.rotation().matrix()
        T[:3, 3] = value.scale() * np.asarray(value.translation())
    else:
        T[:3, :3] = value.rotation().matrix()
        T[:3, 3] = np.asarray(value.translation())
    return T


def reexpress_non_keyframes(
    frame_refs: Mapping[int, tuple[int, np.ndarray]],
    T_world_kf: Mapping[int, np.ndarray],
    scale_world_kf: Mapping[int, float] | None = None,
) -> dict[int, np.ndarray]:
    """World poses of frames tracked against keyframes, after the keyframes moved.

    ``frame_refs``: {frame_id: (kf_id, T_kf_frame)}, the frame's pose relative to its keyframe as
    the tracker measured it (translation in the keyframe's depth units). ``T_world_kf``: optimised
    keyframe poses; ``scale_world_kf``: their Sim(3) scales (world units per keyframe unit; 1 if
    None). Returns {frame_id: T_world_frame}.
    """
    if not frame_refs:
        return {}
    ids = list(frame_refs)
    kf_ids = [int(frame_refs[f][0]) for f in ids]
    missing = sorted(set(kf_ids) - set(T_world_kf))
    if missing:
        raise ValueError(f"frames refer to keyframe(s) {missing} that have no optimised pose")
    T_kf_frame = np.stack([np.asarray(frame_refs[f][1], dtype=np.float64) for f in ids])
    if T_kf_frame.shape[1:] != (4, 4):
        raise ValueError(f"T_kf_frame must be (4, 4) each, got {T_kf_frame.shape[1:]}")
    T_wk = np.stack([np.asarray(T_world_kf[k], dtype=np.float64) for k in kf_ids])
    s = np.array([1.0 if scale_world_kf is None else float(scale_world_kf[k]) for k in kf_ids])
    out = np.tile(np.eye(4), (len(ids), 1, 1))
    out[:, :3, :3] = T_wk[:, :3, :3] @ T_kf_frame[:, :3, :3]
    # the frame's centre in keyframe units, scaled to world units, then placed by the keyframe pose
    out[:, :3, 3] = np.einsum("nij,nj->ni", T_wk[:, :3, :3], s[:, None] * T_kf_frame[:, :3, 3]) + T_wk[:, :3, 3]
    return dict(zip(ids, out))


def blend_spans(
    frame_refs: Mapping[int, tuple[int, np.ndarray]],
    frame_index: Mapping[int, int],
    kf_frame_index: Mapping[int, int],
    next_kf: Mapping[int, int],
    attached: Mapping[int, np.ndarray],
    carried: Mapping[int, np.ndarray],
) -> dict[int, np.ndarray]:
    """Frames between two keyframes without a jump where the next keyframe starts.

    A frame tracked against keyframe k is blended on SE(3) (``Pose3.slerp``) between ``attached[f]``
    (its pose placed from k) and ``carried[f]`` (the same frame placed from the next keyframe
    j = ``next_kf[k]``) by its position alpha = (index - index of k) / (index of j - index of k) in
    the span (sequence indices: ``frame_index`` per frame, ``kf_frame_index`` per keyframe), so k's
    own frame keeps k's pose and the span ends where j begins. Frames with no next keyframe or no
    carried pose keep the attached one. Returns {frame_id: T_world_frame}."""
    out: dict[int, np.ndarray] = {}
    for f, (k, _) in frame_refs.items():
        A = np.asarray(attached[f], np.float64)
        j = next_kf.get(int(k))
        if j is None or f not in carried:
            out[f] = A
            continue
        a, b = kf_frame_index[int(k)], kf_frame_index[j]
        alpha = float(np.clip((frame_index[f] - a) / (b - a), 0.0, 1.0)) if b > a else 0.0
        out[f] = A if alpha <= 0.0 else gtsam.Pose3(A).slerp(alpha, gtsam.Pose3(np.asarray(carried[f], np.float64))).matrix()
    return out


def blend_between_keyframes(
    frame_refs: Mapping[int, tuple[int, np.ndarray]],
    frame_index: Mapping[int, int],
    kf_frame_index: Mapping[int, int],
    T_world_kf: Mapping[int, np.ndarray],
    odometry: Mapping[tuple[int, int], tuple[np.ndarray, float]],
    scale_world_kf: Mapping[int, float] | None = None,
) -> dict[int, np.ndarray]:
    """World poses of frames tracked against keyframes, blended between both keyframes of their span.

    Attached to its own keyframe k alone (``reexpress_non_keyframes``), the last frames of k's span
    disagree with the first frames of the next keyframe j by whatever the optimisation moved j
    relative to k (covisibility and loop edges): on the 7-Scenes excerpt, jumps of several cm. Here
    each frame is also carried to j through the odometry measurement T_k_j (its pose in j:
    T_k_j⁻¹ · T_k_frame, in j's units when Sim(3)), and the two are blended (``blend_spans``).
    ``odometry``: {(k, j): (T_k_j, scale_k_j)} (``PoseGraph.odometry``); j is the first keyframe
    after k that k has an odometry edge to. Frames of a keyframe without one (the last) keep the
    attached pose. Returns {frame_id: T_world_frame}."""
    attached = reexpress_non_keyframes(frame_refs, T_world_kf, scale_world_kf)
    nxt: dict[int, int] = {}
    for i, j in odometry:
        if i in kf_frame_index and j in kf_frame_index and j in T_world_kf and kf_frame_index[j] > kf_frame_index[i]:
            if i not in nxt or kf_frame_index[j] < kf_frame_index[nxt[i]]:
                nxt[i] = j
    via_next: dict[int, tuple[int, np.ndarray]] = {}
    for f, (k, T_k_f) in frame_refs.items():
        j = nxt.get(int(k))
        if j is None:
            continue
        T_k_j, s_k_j = odometry[(int(k), j)]
        T_k_f = np.asarray(T_k_f, dtype=np.float64)
        T_j_f = np.eye(4)
        T_j_f[:3, :3] = T_k_j[:3, :3].T @ T_k_f[:3, :3]
        T_j_f[:3, 3] = T_k_j[:3, :3].T @ (T_k_f[:3, 3] - T_k_j[:3, 3]) / s_k_j
        via_next[f] = (j, T_j_f)
    carried = reexpress_non_keyframes(via_next, T_world_kf, scale_world_kf)
    return blend_spans(frame_refs, frame_index, kf_frame_index, nxt, attached, carried)
