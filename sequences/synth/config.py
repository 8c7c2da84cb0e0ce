"""``SynthConfig``: every parameter of the synthetic sequence generator, with its one default."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass
class SynthConfig:
    # --- sequence -------------------------------------------------------------------------------
    frames: int = 300
    width: int = 320
    height: int = 240
    movers: int = 2  # independently moving people-sized objects
    seed: int = 0
    fps: float = 30.0
    start_time: float = 0.0  # timestamp of frame 0, seconds

    # --- camera intrinsics ------------------------------------------------------------------------
    fov_deg: float = 65.0  # horizontal field of view; square pixels (fy = fx)
    # principal point offset from the image centre, as a fraction of (W, H): real cameras have one,
    # and an asymmetric K catches code that silently assumes cx = W/2
    principal_offset: tuple[float, float] = (0.02, -0.015)

    # --- scene ----------------------------------------------------------------------------------
    room_size: tuple[float, float, float] = (7.0, 6.0, 2.8)  # x, y, height (z up), metres
    furniture_band: float = 0.75  # furniture stands within this distance of the walls
    furniture: int = 6  # tables, shelves and cabinets along the walls (one of each first)
    random_boxes: int = 5  # boxes on the floor along the walls
    posters: int = 6  # flat pictures on the walls

    # --- camera motion (hand-held) ----------------------------------------------------------------
    camera_height: tuple[float, float] = (1.25, 1.6)  # eye height range, metres
    camera_clearance: float = 0.3  # extra distance the camera keeps from the furniture band
    camera_reach: float = 0.8  # the camera wanders at most this far (m) from its centre, per axis
    camera_speed: float = 0.3  # mean translational speed, m/s
    camera_max_rotation_deg_s: float = 30.0  # bound on the camera's angular speed
    camera_yaw_drift_deg_s: float = 0.0  # > 0 turns the camera steadily around the room
    camera_pitch_deg: float = -12.0  # mean tilt (negative = looking down)
    camera_pitch_amp_deg: float = 5.0
    camera_roll_amp_deg: float = 3.0
    camera_shake_m: float = 0.002  # hand tremor: small high-frequency position wobble...
    camera_shake_deg: float = 0.12  # ... and rotation wobble

    # --- movers ---------------------------------------------------------------------------------
    mover_size: tuple[float, float, float] = (0.5, 0.35, 1.7)  # width, depth, height, metres
    mover_speed: float = 1.0  # walking speed, m/s
    mover_camera_clearance: float = 1.2  # horizontal distance a mover keeps from the camera
    mover_in_view: float = 0.8  # fraction of waypoints placed inside the camera's view
    mover_points_per_frame: int = 300  # samples of each mover's surface per frame in movers.ply

    # --- image formation ------------------------------------------------------------------------
    ambient: float = 0.35
    light_dir: tuple[float, float, float] = (0.35, 0.25, 1.0)  # towards the main light, world frame
    light_strength: float = 0.5
    fill_dir: tuple[float, float, float] = (-0.6, -0.8, 0.2)
    fill_strength: float = 0.2
    rgb_noise_std: float = 1.0  # sensor noise, 8-bit grey levels (0 disables)

    # --- depth sensor (sequences/synth/sensor.py: a structured-light camera, Kinect v1 class) ----------
    # "sensor": the written depth has the sensor's noise, quantisation and holes; "exact": the ray-cast
    # z-depth (only the PNG's 1/5000 m quantisation), as before the sensor model existed
    depth_model: Literal["sensor", "exact"] = "sensor"
    depth_noise_base: float = 0.0012  # axial sigma = base + quadratic (z - z0)^2 + angle term, metres
    depth_noise_quadratic: float = 0.0019  # (Nguyen, Izadi & Lovell 2012, fitted on a Kinect v1)
    depth_noise_z0: float = 0.4
    depth_noise_angle: float = 0.0001  # x theta^2 / (pi/2 - theta)^2 / sqrt(z)
    depth_disparity_fb: float = 43.5  # focal (px, native 640 wide) x baseline (m) of the disparity
    depth_disparity_step: float = 0.125  # disparity quantisation, pixels (1/8: steps of 2.9 mm at 1 m)
    depth_baseline_m: float = 0.075  # projector to the camera's +x: shadows beside nearer objects (0: none)
    depth_edge_jump: float = 0.05  # a depth discontinuity: neighbours differ by > this x the nearer depth
    depth_edge_dropout: float = 0.5  # probability that a pixel within 1 px of a discontinuity is a hole
    depth_grazing_start_deg: float = 65.0  # holes on grazing surfaces from this incidence angle ...
    depth_max_incidence_deg: float = 82.0  # ... increasingly often, always beyond this one
    depth_range_m: tuple[float, float] = (0.4, 8.0)  # the working range; holes outside it

    # --- pseudo-depth (simulated single-image teacher, sequences/synth/pseudo_depth.py) ------------------
    # "network": errors as a monocular network makes them (boundaries smoothed and shifted, thin
    # structures flattened into what is behind them, local scale drift); "exact": smoothing within
    # each surface id (exact object boundaries), as before the network model existed
    pseudo_model: Literal["network", "exact"] = "network"
    pseudo_scale_range: tuple[float, float] = (0.3, 3.0)  # global scale per frame, log-uniform
    pseudo_shift_range: tuple[float, float] = (-0.3, 0.3)  # shift, a fraction of the smallest depth**gamma
    pseudo_gamma_range: tuple[float, float] = (0.85, 1.15)  # monotone non-linearity depth**gamma
    pseudo_distortion: float = 0.04  # std of the smooth multiplicative error (log units)
    pseudo_distortion_cells: int = 3  # its spatial frequency: control-point spacings across the image
    pseudo_smooth_px: float = 1.5  # Gaussian smoothing of the geometry within surfaces, pixels
    pseudo_noise: float = 0.01  # std of the log-depth noise that is smooth within each surface...
    pseudo_noise_cells: int = 12  # ... at this spatial frequency (control-point spacings across the image)
    pseudo_noise_after: float = 0.0003  # white log-depth noise on top (small: normals from it stay usable)
    # "network" model only:
    pseudo_boundary_blur_px: float = 2.0  # Gaussian blur of log-depth across everything (soft boundaries)
    pseudo_boundary_shift_px: float = 1.0  # std of a smooth displacement field: boundaries off the RGB edges
    pseudo_thin_px: int = 7  # structures nearer than their surroundings and narrower than this (px) are thin ...
    pseudo_thin_pull: tuple[float, float] = (0.5, 1.15)  # ... pulled this far towards the depth behind them,
    # per thin part (1 = flattened into the background, > 1 = behind it: an ordering error)
    pseudo_drift: float = 0.06  # std (log units) of a local scale drift, on top of pseudo_distortion ...
    pseudo_drift_cells: int = 2  # ... at this spatial frequency

    def validate(self) -> None:
        """Raise ValueError naming the field for values the generator cannot work with."""
        checks = [
            (self.frames >= 3, "frames", "at least 3"),
            (self.width >= 16 and self.height >= 16, "width/height", "at least 16 pixels"),
            (self.movers >= 0, "movers", "0 or more"),
            (self.fps > 0, "fps", "positive"),
            (0 < self.fov_deg < 150, "fov_deg", "in (0, 150)"),
            (len(self.room_size) == 3 and min(self.room_size) > 0, "room_size", "three positive sizes"),
            (
                min(self.room_size[:2]) > 2 * (self.furniture_band + self.camera_clearance) + 1.0,
                "room_size",
                "large enough to leave free floor inside the furniture band",
            ),
            (0 < self.camera_height[0] <= self.camera_height[1] < self.room_size[2] - 0.2, "camera_height",
             "an increasing range below the ceiling"),
            (self.camera_speed >= 0, "camera_speed", "non-negative"),
            (self.camera_max_rotation_deg_s > 0, "camera_max_rotation_deg_s", "positive"),
            (self.mover_speed > 0, "mover_speed", "positive"),
            (min(self.mover_size) > 0 and self.mover_size[2] < self.room_size[2], "mover_size",
             "positive and lower than the room"),
            (0 <= self.mover_in_view <= 1, "mover_in_view", "in [0, 1]"),
            (self.mover_points_per_frame >= 1, "mover_points_per_frame", "at least 1"),
            (self.rgb_noise_std >= 0, "rgb_noise_std", "non-negative"),
            (self.depth_model in ("sensor", "exact"), "depth_model", "'sensor' or 'exact'"),
            (self.pseudo_model in ("network", "exact"), "pseudo_model", "'network' or 'exact'"),
            (min(self.depth_noise_base, self.depth_noise_quadratic, self.depth_noise_angle) >= 0,
             "depth_noise_*", "non-negative"),
            (self.depth_disparity_fb > 0 and self.depth_disparity_step > 0, "depth_disparity_fb/step", "positive"),
            (0 <= self.depth_edge_dropout <= 1, "depth_edge_dropout", "in [0, 1]"),
            (self.depth_edge_jump > 0, "depth_edge_jump", "positive"),
            (0 < self.depth_grazing_start_deg <= self.depth_max_incidence_deg <= 90, "depth_max_incidence_deg",
             "at least depth_grazing_start_deg (> 0) and at most 90"),
            (0 <= self.depth_range_m[0] < self.depth_range_m[1], "depth_range_m", "an increasing range from >= 0"),
            (0 < self.pseudo_scale_range[0] <= self.pseudo_scale_range[1], "pseudo_scale_range",
             "a positive increasing range"),
            (-1 < self.pseudo_shift_range[0] <= self.pseudo_shift_range[1], "pseudo_shift_range",
             "an increasing range above -1 (pseudo-depth stays positive)"),
            (0 < self.pseudo_gamma_range[0] <= self.pseudo_gamma_range[1], "pseudo_gamma_range",
             "a positive increasing range"),
            (self.pseudo_distortion_cells >= 1, "pseudo_distortion_cells", "at least 1"),
            (self.pseudo_noise_cells >= 1, "pseudo_noise_cells", "at least 1"),
            (min(self.pseudo_distortion, self.pseudo_smooth_px, self.pseudo_noise, self.pseudo_noise_after) >= 0,
             "pseudo_*", "non-negative"),
            (min(self.pseudo_boundary_blur_px, self.pseudo_boundary_shift_px, self.pseudo_drift) >= 0,
             "pseudo_boundary_*/pseudo_drift", "non-negative"),
            (self.pseudo_thin_px >= 0, "pseudo_thin_px", "0 (off) or more"),
            (self.pseudo_thin_pull[0] <= self.pseudo_thin_pull[1], "pseudo_thin_pull", "an increasing range"),
            (self.pseudo_drift_cells >= 1, "pseudo_drift_cells", "at least 1"),
        ]
        for ok, name, expected in checks:
            if not ok:
                raise ValueError(f"synth config: {name} must be {expected} (got {self._value(name)})")

    def _value(self, name: str):
        if name == "width/height":
            return f"{self.width}x{self.height}"
        if name == "pseudo_*":
            return (self.pseudo_distortion, self.pseudo_smooth_px, self.pseudo_noise, self.pseudo_noise_after)
        if name == "pseudo_boundary_*/pseudo_drift":
            return (self.pseudo_boundary_blur_px, self.pseudo_boundary_shift_px, self.pseudo_drift)
        if name == "depth_noise_*":
            return (self.depth_noise_base, self.depth_noise_quadratic, self.depth_noise_angle)
        if name == "depth_disparity_fb/step":
            return (self.depth_disparity_fb, self.depth_disparity_step)
        return getattr(self, name)
