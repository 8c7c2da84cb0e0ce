"""Per-frame record of the flow tracker for metrics.json and rerun, and the mask overlay images.

``MonoRecorder.frame(n, frame, outcome)`` keeps each frame's chosen motion model and step scale
(``FlowTrackOutcome.record``; ``span_factor``: what its step length was multiplied by when its
keyframe span closed, None when it was not), logs them to rerun as scalars under ``mono/`` (when logging), and for
``MonoConfig.overlay_frames`` frames spread over the run writes ``masks_overlay/<frame>.png``: the
frame with its flow mover mask (red) and, when a keyframe's depth-consistency mask is known for it,
the keyframe side by side with the keyframe mover mask (the flow mask voted over its frames).
``summary()`` goes to metrics.json under ``mono``.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from vo.mono.tracker import MODELS

_MODEL_ID = {m: i for i, m in enumerate(MODELS)}


def overlay(image: np.ndarray, mask: np.ndarray | None, colour=(255, 40, 40), alpha: float = 0.55) -> np.ndarray:
    """RGB uint8 image with ``mask`` tinted and outlined."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
    out = img.copy()
    if mask is not None and mask.any():
        m = mask.astype(bool)
        out[m] = ((1 - alpha) * out[m] + alpha * np.asarray(colour, np.float64)).astype(np.uint8)
        contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(out, contours, -1, tuple(int(c) for c in colour), 1)
    return out


def _label(img: np.ndarray, text: str) -> np.ndarray:
    out = img.copy()
    cv2.putText(out, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(out, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return out


class MonoRecorder:
    def __init__(self, out_dir: str | Path, n_frames: int, overlay_frames: int, logger=None):
        self.out = Path(out_dir)
        self.records: list[dict] = []
        self._by_frame: dict[int, dict] = {}
        self.logger = logger
        k = max(int(overlay_frames), 0)
        # frames spread over the run (not the first: it has no flow); at least 1 apart
        self.overlay_at = set(np.unique(np.linspace(1, max(n_frames - 1, 1), k).astype(int)).tolist()) if k else set()
        self.overlays: list[str] = []

    def frame(self, n: int, frame, outcome, kf_image=None) -> None:
        rec = {"frame": int(n), **outcome.record(), "span_factor": None}
        self.records.append(rec)
        self._by_frame[int(n)] = rec
        lg = self.logger
        if lg is not None and getattr(lg, "enabled", False):
            lg.log_scalars("mono", {"model": _MODEL_ID.get(rec["model"], -1), "scale": rec["scale"],
                                    "parallax_px": rec["parallax_px"], "inlier_ratio": rec["inlier_ratio"],
                                    "depth_exponent": rec.get("depth_exponent")})
        if n in self.overlay_at:
            self._overlay(n, frame, outcome, kf_image)

    def span_factor(self, n: int, factor: float) -> None:
        """Frame ``n``'s step length was multiplied by ``factor`` when its span closed
        (``vo.mono.scale.span_step_factors``)."""
        rec = self._by_frame.get(int(n))
        if rec is not None:
            rec["span_factor"] = round(float(factor), 5)

    def _overlay(self, n, frame, outcome, kf_image) -> None:
        d = self.out / "masks_overlay"
        d.mkdir(parents=True, exist_ok=True)
        cur = _label(overlay(frame.image, outcome.mask_cur), f"frame {n}: {outcome.model}, movers {0 if outcome.mask_cur is None else outcome.mask_cur.mean():.1%}")
        tiles = [cur]
        if kf_image is not None and outcome.mask_kf is not None:
            tiles.append(_label(overlay(kf_image, outcome.mask_kf), "keyframe: flow movers"))
        img = np.concatenate(tiles, 1)
        path = d / f"{int(frame.index):06d}.png"
        cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        self.overlays.append(str(path.relative_to(self.out)))

    def summary(self) -> dict:
        counts: dict[str, int] = {}
        for r in self.records:
            counts[r["model"]] = counts.get(r["model"], 0) + 1
        scales = [r["scale"] for r in self.records if r["model"] == "essential" and r["scale"] is not None]
        return {
            "models": counts,
            "essential_scale_median": float(np.median(scales)) if scales else None,
            "depth_exponent_final": self.records[-1].get("depth_exponent") if self.records else None,
            "overlays": self.overlays,
            "per_frame": self.records,
        }
