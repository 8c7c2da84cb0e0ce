"""Which intrinsics, distortion and depth units a sequence uses, and where each came from.

Precedence (first that applies wins): explicit options (``open_sequence(K=..., depth_scale=...)``,
``--intrinsics``, ``--depth-scale``) > ``sequence.yaml`` > files in the folder (``cam.txt``,
KITTI ``calib.txt``) and dataset-name rules (``intrinsics.dataset_camera_for_path``) > guesses
(a 60° horizontal field of view, announced with a ``GuessWarning`` and recorded in ``describe()``).

One exception is deliberate: for a dataset whose depth is *not* registered to RGB (7-Scenes), the
folder's ``cam.txt`` is the depth camera's, so the rule's measured RGB K is used for the images
and cam.txt becomes ``depth_K``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sequences.descriptor import SequenceDescriptor
from sequences.intrinsics import DatasetCamera

DEFAULT_FOV_DEG = 60.0  # horizontal field of view assumed when nothing states the intrinsics


@dataclass
class Sensor:
    """The camera model of a sequence at its *source* resolution (before any resize/crop)."""

    K: np.ndarray | None  # RGB intrinsics; None until a field-of-view guess fills it (needs the size)
    K_source: str
    distortion: np.ndarray | None = None  # OpenCV k1 k2 p1 p2 [k3]; None = pinhole
    depth_scale: float | None = None  # raw units per metre; None when the sequence has no depth
    depth_scale_source: str = ""
    depth_invalid: tuple[float, ...] = ()  # raw values besides 0 that mean "no depth"
    depth_K: np.ndarray | None = None  # set when depth is NOT registered to RGB
    T_rgb_depth: np.ndarray | None = None  # depth camera -> RGB camera
    depth_K_source: str = ""
    dataset: str | None = None  # the dataset-name rule that applied
    guesses: list[str] = field(default_factory=list)
    fov_deg: float = DEFAULT_FOV_DEG


def resolve_sensor(
    options,
    desc: SequenceDescriptor,
    dataset: DatasetCamera | None,
    folder_K: list[tuple[str, np.ndarray | None]],
    *,
    has_depth: bool,
    depth_scale_hints: list[tuple[str, float | None]] = (),
    default_depth_scale: tuple[str, float] | None = None,
) -> Sensor:
    """``folder_K``: intrinsics found in the folder, in order of preference, e.g. [("cam.txt", K)].
    ``depth_scale_hints``: scales stated by the folder (e.g. a depth.txt comment saying millimetres)."""
    # the folder's cam.txt is the depth camera's for such a dataset, with or without reading depth
    unregistered_rule = dataset is not None and dataset.depth_K is not None
    folder_K = [(label, K) for label, K in folder_K if K is not None]

    # --- RGB intrinsics and distortion
    candidates: list[tuple[str, np.ndarray | None, np.ndarray | None]] = []
    if options.K is not None:
        candidates.append(("option K", options.K, options.distortion))
    if desc.K is not None:
        candidates.append((f"{desc.path}: K", desc.K, desc.distortion))
    if unregistered_rule:
        candidates.append((f"dataset rule: {dataset.name} RGB camera", dataset.K, dataset.distortion))
    candidates += [(label, K, None) for label, K in folder_K]
    if dataset is not None and dataset.K is not None:
        candidates.append((f"dataset rule: {dataset.name}", dataset.K, dataset.distortion))
    if candidates:
        K_source, K, distortion = candidates[0]
        K = K.copy()
    else:
        K, K_source, distortion = None, "guess", None
    # explicit distortion options/descriptor apply to whatever K was chosen, except that an explicit
    # K without an explicit distortion means "pinhole" (a rule's distortion belongs to the rule's K)
    if options.distortion is not None:
        distortion = options.distortion
    elif desc.distortion is not None and options.K is None:
        distortion = desc.distortion

    sensor = Sensor(K=K, K_source=K_source, distortion=distortion, dataset=dataset.name if dataset else None)
    sensor.fov_deg = options.fov_deg if options.fov_deg is not None else DEFAULT_FOV_DEG
    if not has_depth:
        return sensor

    # --- depth units
    scales = [("option depth_scale", options.depth_scale), (f"{desc.path}: depth_scale", desc.depth_scale)]
    if dataset is not None:
        scales.append((f"dataset rule: {dataset.name}", dataset.depth_scale))
    scales += list(depth_scale_hints)
    if default_depth_scale is not None:
        scales.append(default_depth_scale)
    chosen = next(((label, s) for label, s in scales if s is not None), None)
    if chosen is None:
        raise_missing_scale(desc)
    sensor.depth_scale_source, sensor.depth_scale = chosen[0], float(chosen[1])
    invalid = set(options.depth_invalid) | set(desc.depth_invalid)
    if dataset is not None:
        invalid |= set(dataset.depth_invalid)
    sensor.depth_invalid = tuple(sorted(invalid))

    # --- depth camera (only when depth is not registered to RGB)
    if desc.depth_K is not None:
        sensor.depth_K, sensor.depth_K_source = desc.depth_K.copy(), f"{desc.path}: depth_K"
    elif unregistered_rule:
        if folder_K:  # the folder's cam.txt describes the depth camera for such datasets
            sensor.depth_K, sensor.depth_K_source = folder_K[0][1].copy(), f"{folder_K[0][0]} (depth camera, {dataset.name})"
        else:
            sensor.depth_K, sensor.depth_K_source = dataset.depth_K.copy(), f"dataset rule: {dataset.name}"
    if sensor.depth_K is not None:
        if desc.T_rgb_depth is not None:
            sensor.T_rgb_depth = desc.T_rgb_depth.copy()
        elif unregistered_rule and dataset.T_rgb_depth is not None:
            sensor.T_rgb_depth = dataset.T_rgb_depth.copy()
        else:
            sensor.T_rgb_depth = np.eye(4)
    return sensor


def raise_missing_scale(desc: SequenceDescriptor):
    from sequences.errors import SequenceError

    where = desc.path if desc.path is not None else "the sequence"
    raise SequenceError(
        f"{where}: the depth scale is unknown: pass depth_scale= (--depth-scale) or set depth_scale in sequence.yaml"
    )
