"""Synthetic dynamic RGB-D sequences (``scvo synth OUT``): a textured room with furniture, a hand-held
camera and people-sized objects walking independently through the view, rendered with Open3D's
``RaycastingScene``. Every frame has metric depth, the camera pose, a mask of the moving objects and
a simulated pseudo-depth, so each part of scvo can be tested end to end offline.

Realism models, both on by default and each selectable in ``SynthConfig`` (``scvo synth
--exact-depth / --exact-teacher``):
- ``depth_model``: ``sensor`` writes what a structured-light camera measures (depth-dependent noise,
  disparity quantisation, projector shadows and holes at depth edges and on grazing surfaces;
  ``sensor.py``); ``exact`` the ray-cast z-depth;
- ``pseudo_model``: ``network`` simulates a monocular network's errors (soft and shifted boundaries,
  thin structures flattened with ordering errors, local scale drift; ``pseudo_depth.py``); ``exact``
  smooths within each surface id (exact object boundaries).
The pose, mask, meshes and movers are exact either way; ``Renderer.render_frame`` gives exact depth.

Output layout (other parts of scvo rely on it exactly)::

    OUT/
      rgb/<ts>.png           8-bit RGB; names are timestamps "%.6f", 30 fps by default (frame 0 at 0.0)
      depth/<ts>.png         16-bit, metres x 5000, 0 = invalid (no hit, or a sensor hole)
      mask/<ts>.png          8-bit, 255 where a moving object is the visible surface, 0 elsewhere
      pseudo_depth/<ts>.npy  float32 HxW, simulated teacher output: depth-like (larger = farther),
                             unknown scale & shift per frame, smooth, noisy, ordering kept
                             between clearly different depths (boundaries: see pseudo_model)
      rgb.txt depth.txt mask.txt   TUM-style lists ("# comment" header, then "timestamp path")
      groundtruth.txt        TUM format T_world_cam for every frame (exact, same timestamps)
      cam.txt                3x3 K (pixel centres at integer coordinates)
      sequence.yaml          {format: tum, depth_scale: 5000, masks: mask.txt, K: [[...]], fps: 30,
                             synthetic: true}; written last, so its presence means "complete"
      scene_static.ply       triangle mesh of the static scene (world frame, metres)
      movers.ply             points on the movers' surfaces at every frame's pose (their swept volume)
      movers.txt             per frame and mover: "timestamp mover_id tx ty tz qx qy qz qw" (T_world_mover)
      synth_config.yaml      the SynthConfig used (scvo_base.config.save_config); load_config reproduces it

World frame: z up, floor at z = 0, room centred on the origin. Camera frame: OpenCV (x right, y
down, z forward); depth is z.
"""

from sequences.synth.config import SynthConfig
from sequences.synth.generate import DEPTH_SCALE, SyntheticWorld, build_world, generate_sequence, sample_mover_surfaces
from sequences.synth.motion import camera_trajectory, frame_times, mover_trajectories
from sequences.synth.pseudo_depth import simulate_pseudo_depth
from sequences.synth.render import RenderedFrame, Renderer, intrinsics
from sequences.synth.scene import MoverModel, StaticScene, Surface, build_mover, build_static_scene
from sequences.synth.sensor import simulate_sensor_depth

__all__ = [
    "DEPTH_SCALE",
    "MoverModel",
    "RenderedFrame",
    "Renderer",
    "StaticScene",
    "Surface",
    "SynthConfig",
    "SyntheticWorld",
    "build_mover",
    "build_static_scene",
    "build_world",
    "camera_trajectory",
    "frame_times",
    "generate_sequence",
    "intrinsics",
    "mover_trajectories",
    "sample_mover_surfaces",
    "simulate_pseudo_depth",
    "simulate_sensor_depth",
]
