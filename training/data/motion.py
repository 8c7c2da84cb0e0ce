"""How much the camera moved between two frames: the static-camera filter's measure.

Both measures work on greyscale frames shrunk to a small analysis width (motion is a coarse
property; this keeps a 500-frame sequence to about two seconds). ``intensity`` is the mean absolute
grey-level difference computed in float32: the classic bug is ``abs(a - b)`` on uint8 arrays, where
1 - 2 wraps to 255, so a static pair with one grey level of noise looks like strong motion and is
kept. ``flow`` is the median magnitude of OpenCV's Farneback dense optical flow, expressed in pixels
of the training resolution; the median follows the background, so a person walking past a static
camera does not count as camera motion, and unlike the intensity difference it is blind to noise
and slow lighting changes.
"""

from __future__ import annotations

from collections import deque

import cv2
import numpy as np

MEASURES = ("flow", "intensity")


def analysis_size(src_size: tuple[int, int], analysis_width: int) -> tuple[int, int]:
    w, h = src_size
    aw = min(int(analysis_width), w)
    return aw, max(8, int(round(h * aw / w)))


def to_grey(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> (h, w) uint8 grey at ``size`` (W, H), area-averaged."""
    grey = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
    if (grey.shape[1], grey.shape[0]) != tuple(size):
        grey = cv2.resize(grey, tuple(size), interpolation=cv2.INTER_AREA)
    return grey


def pair_motion(a: np.ndarray, b: np.ndarray, measure: str, px_scale: tuple[float, float] = (1.0, 1.0)) -> float:
    """Motion between two grey frames of equal size.

    intensity: mean |a - b| in grey levels (float arithmetic). flow: median |flow| in pixels, each
    flow component multiplied by ``px_scale`` (analysis -> training pixels).
    """
    if a.shape != b.shape:
        raise ValueError(f"frames to compare differ in size: {a.shape} vs {b.shape}")
    if measure == "intensity":
        return float(np.abs(a.astype(np.float32) - b.astype(np.float32)).mean())
    if measure == "flow":
        flow = cv2.calcOpticalFlowFarneback(a, b, None, 0.5, 3, 15, 3, 5, 1.2, 0)
        return float(np.median(np.hypot(flow[..., 0] * px_scale[0], flow[..., 1] * px_scale[1])))
    raise ValueError(f"motion measure must be one of {', '.join(MEASURES)}, got {measure!r}")


def sequence_motion(images, frame_skip: int, measure: str, analysis_width: int, train_size: tuple[int, int],
                    progress: bool = False, desc: str = "motion") -> np.ndarray:
    """motion[i] = motion between frames i and i + frame_skip, for an (N, H, W, 3) uint8 array-like.

    Frames are read in order once (a memory-mapped cache streams), keeping frame_skip + 1 in memory.
    """
    from tqdm import tqdm

    n = len(images)
    k = int(frame_skip)
    if n <= k:
        return np.zeros(0, np.float32)
    src_size = (images.shape[2], images.shape[1])
    size = analysis_size(src_size, analysis_width)
    px_scale = (train_size[0] / size[0], train_size[1] / size[1])
    window: deque[np.ndarray] = deque(maxlen=k + 1)
    out = np.empty(n - k, np.float32)
    for i in tqdm(range(n), desc=desc, unit="frame", disable=not progress):
        window.append(to_grey(np.asarray(images[i]), size))
        if i >= k:
            out[i - k] = pair_motion(window[0], window[-1], measure, px_scale)
    return out


def moving_targets(motion: np.ndarray, num_frames: int, frame_skip: int, min_motion: float) -> np.ndarray:
    """(N,) bool: target t has both references inside the sequence and both pairs
    (t - k, t), (t, t + k) move at least ``min_motion``. ``motion`` is ``sequence_motion``'s output."""
    k = int(frame_skip)
    keep = np.zeros(num_frames, bool)
    if num_frames < 2 * k + 1:
        return keep
    if len(motion) != num_frames - k:
        raise ValueError(f"motion has {len(motion)} pairs, expected {num_frames - k} for {num_frames} frames, skip {k}")
    t = np.arange(k, num_frames - k)
    keep[t] = (motion[t - k] >= min_motion) & (motion[t] >= min_motion)
    return keep


def frame_skip_for_motion(images, train_size: tuple[int, int], target_px: float, max_skip: int,
                          pairs: int = 48, analysis_width: int = 160) -> tuple[int, float]:
    """(the frame skip k whose pairs move about ``target_px``, the median motion of adjacent frames).

    ``images``: a sequence of (H, W, 3) uint8 frames (indexable, ``len``). The ``flow`` motion of up to
    ``pairs`` adjacent pairs spread over the sequence, in training pixels, is taken as growing in
    proportion to the skip: k = ceil(target_px / median), clipped to 1 .. ``max_skip`` and to what
    leaves half the frames as targets. A 30 Hz hand-held camera moves about a pixel per frame at
    160x128: with t +- 1 the parallax the photometric loss learns depth from is sub-pixel.
    """
    n = len(images)
    if n < 3:
        return 1, float("nan")
    starts = np.unique(np.linspace(0, n - 2, min(int(pairs), n - 1)).round().astype(int))
    first = np.asarray(images[int(starts[0])])
    size = analysis_size((first.shape[1], first.shape[0]), analysis_width)
    px_scale = (train_size[0] / size[0], train_size[1] / size[1])
    motion = []
    for i in starts:  # ascending: a video decodes forward
        a = to_grey(np.asarray(images[int(i)]), size)
        b = to_grey(np.asarray(images[int(i) + 1]), size)
        motion.append(pair_motion(a, b, "flow", px_scale))
    med = float(np.median(motion))
    limit = max(1, min(int(max_skip), (n - 1) // 4))  # t - k .. t + k: at least half the frames stay targets
    if not med > 0:
        return limit, med
    return int(np.clip(np.ceil(target_px / med - 1e-9), 1, limit)), med
