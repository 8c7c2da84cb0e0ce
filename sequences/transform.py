"""The per-frame image pipeline, set up once per sequence: undistort → register depth → crop/resize.

- Undistortion (when the camera has distortion): ``cv2.initUndistortRectifyMap`` once, keeping K
  as the new camera matrix, then ``cv2.remap`` per frame — bilinear for RGB, nearest for depth and
  masks (blending depths across an edge would invent surfaces between foreground and background).
- Registration (depth from a separate depth camera, ``Sensor.depth_K``): see ``registration``.
- Crop/resize (``intrinsics.plan_resize``): RGB with ``INTER_AREA`` when shrinking (anti-aliased)
  and ``INTER_LINEAR`` otherwise; depth and masks with ``INTER_NEAREST_EXACT``, whose sampling is
  pixel-centre aligned like the K update (plain ``INTER_NEAREST`` is off by up to half a pixel).
"""

from __future__ import annotations

import cv2
import numpy as np

from sequences.camera import Sensor
from sequences.errors import SequenceError
from sequences.intrinsics import ResizePlan, plan_resize
from sequences.registration import DepthRegistration


class FrameTransform:
    def __init__(
        self,
        sensor: Sensor,
        rgb_size: tuple[int, int],
        depth_size: tuple[int, int] | None,
        out_size: tuple[int, int] | None,
        crop="center",
        register_depth: bool = True,
        image_dtype: str = "uint8",
    ):
        if sensor.K is None:
            raise ValueError("sensor K must be resolved before building the transform")
        self.sensor = sensor
        self.rgb_size = tuple(rgb_size)
        self.depth_size = None if depth_size is None else tuple(depth_size)
        self.image_dtype = image_dtype
        K = sensor.K
        self._maps = None
        if sensor.distortion is not None:
            self._maps = cv2.initUndistortRectifyMap(K, sensor.distortion, None, K, self.rgb_size, cv2.CV_32FC1)
        self.rgb_plan: ResizePlan = plan_resize(self.rgb_size, out_size, crop)
        self.K = self.rgb_plan.apply_K(K)
        self.size = self.rgb_plan.out_size

        # where the depth lives: "aligned" (registered by the sensor/driver), "registered" (we warp
        # it into the RGB camera), "raw" (its own camera, depth_K)
        self.registration: DepthRegistration | None = None
        self.depth_plan: ResizePlan | None = None
        self.depth_K: np.ndarray | None = None
        self.depth_mode = None
        if self.depth_size is not None:
            if sensor.depth_K is None:
                if self.depth_size != self.rgb_size:
                    raise SequenceError(
                        f"depth images are {self.depth_size[0]}x{self.depth_size[1]} but RGB images are "
                        f"{self.rgb_size[0]}x{self.rgb_size[1]}: if the depth is not registered to RGB, give "
                        f"depth_K (and T_rgb_depth) in sequence.yaml"
                    )
                self.depth_mode = "aligned"
            elif register_depth:
                self.depth_mode = "registered"
                self.registration = DepthRegistration(
                    sensor.depth_K, self.depth_size, K, self.rgb_size, sensor.T_rgb_depth
                )
            else:
                self.depth_mode = "raw"
            if self.depth_mode == "raw":
                dcrop = crop if (self.depth_size == self.rgb_size or not isinstance(crop, (tuple, list))) else "center"
                dout = out_size
                self.depth_plan = plan_resize(self.depth_size, dout, dcrop)
                self.depth_K = self.depth_plan.apply_K(sensor.depth_K)
            else:
                self.depth_plan = self.rgb_plan
                self.depth_K = self.K

    # --- per frame ------------------------------------------------------------------------------

    def image(self, rgb: np.ndarray) -> np.ndarray:
        if self._maps is not None:
            rgb = cv2.remap(rgb, self._maps[0], self._maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        out = _resize(rgb, self.rgb_plan, cv2.INTER_AREA if self.rgb_plan.shrinks else cv2.INTER_LINEAR)
        if self.image_dtype == "float32":
            out = out.astype(np.float32) * np.float32(1.0 / 255.0)
        return out

    def depth(self, depth_m: np.ndarray) -> np.ndarray:
        if self.depth_mode == "aligned" and self._maps is not None:
            depth_m = cv2.remap(depth_m, self._maps[0], self._maps[1], cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT)
        elif self.depth_mode == "registered":
            depth_m = self.registration(depth_m)
        return _resize(depth_m, self.depth_plan, cv2.INTER_NEAREST_EXACT)

    def mask(self, mask: np.ndarray) -> np.ndarray:
        m = mask.astype(np.uint8)
        if self._maps is not None:
            m = cv2.remap(m, self._maps[0], self._maps[1], cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT)
        return _resize(m, self.rgb_plan, cv2.INTER_NEAREST_EXACT) > 0

    def describe(self) -> dict:
        s = self.sensor
        out = {
            "source_size": list(self.rgb_size),
            "size": list(self.size),
            "crop_box": list(self.rgb_plan.box),
            "K": self.K.tolist(),
            "K_source_resolution": s.K.tolist(),
            "K_source": s.K_source,
            "distortion": None if s.distortion is None else s.distortion.tolist(),
            "undistorted": self._maps is not None,
            "depth": self.depth_mode,
        }
        if self.depth_mode is not None:
            out["depth_K"] = self.depth_K.tolist()
            out["depth_size"] = list(self.depth_plan.out_size)
        if self.registration is not None:
            out["registration"] = self.registration.describe()
        return out


def _resize(x: np.ndarray, plan: ResizePlan, interpolation: int) -> np.ndarray:
    if plan.is_identity:
        return x
    x0, y0, w, h = plan.box
    x = x[y0 : y0 + h, x0 : x0 + w]
    if (w, h) == plan.out_size:
        return np.ascontiguousarray(x)
    return cv2.resize(x, plan.out_size, interpolation=interpolation)
