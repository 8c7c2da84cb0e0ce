"""Video files (mp4, avi, mov, mkv, ...) decoded lazily with ``cv2.VideoCapture``.

- Frame count: ``CAP_PROP_FRAME_COUNT`` is only an estimate for many containers, so it is checked
  at open (the last frame must decode and the one after must not); if that fails the frames are
  counted by grabbing through the file once.
- Access: reading forward decodes forward (a short jump grabs the frames in between); a jump
  backwards or far ahead seeks with ``CAP_PROP_POS_FRAMES`` — but only if seeking was verified at
  open to land on exactly the frame sequential decoding gives (some codecs/containers seek to the
  previous key frame). Otherwise it falls back to re-opening and decoding forward. ``describe()``
  records which.
- Timestamps: frame index / fps, fps from the option, sequence.yaml, or the container.
- Safe with DataLoader workers: each process opens its own capture (the capture is not pickled).
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import tempfile
import threading
from pathlib import Path

import cv2
import numpy as np

from sequences.base import SequenceIndex, SequenceOptions, UnreadableFrameError, read_ground_truth
from sequences.camera import resolve_sensor
from sequences.descriptor import SequenceDescriptor
from sequences.errors import SequenceError
from sequences.intrinsics import read_K_file, warn_guess

VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm", ".mpg", ".mpeg", ".wmv", ".flv")
FORWARD_GRAB_LIMIT = 48  # frames: a forward jump shorter than this decodes through instead of seeking
SEEK_CHECK_FRAME = 37  # frame compared after sequential decoding vs seeking (not a key-frame multiple)
DEFAULT_FPS = 30.0


@contextlib.contextmanager
def _captured_stderr():
    """Redirect file descriptor 2 (where FFmpeg's C code writes) to a temporary file; yields a
    function returning the captured lines (FFmpeg's ``[codec @ 0x...] `` prefix removed)."""
    sys.stderr.flush()
    saved = os.dup(2)
    tmp = tempfile.TemporaryFile(mode="w+b")
    os.dup2(tmp.fileno(), 2)
    restored = False

    def restore():
        nonlocal restored
        if not restored:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            restored = True

    def lines() -> list[str]:
        restore()
        tmp.seek(0)
        text = tmp.read().decode("utf-8", "replace")
        return [re.sub(r"^\[[^\]]*@ 0x[0-9a-f]+\]\s*", "", ln).strip() for ln in text.splitlines() if ln.strip()]

    try:
        yield lines
    finally:
        restore()
        tmp.close()


class VideoFrames:
    def __init__(self, path: str | os.PathLike):
        self.video = str(path)
        self._cap = None
        self._pid = None
        self._pos = 0  # index of the frame the next read() returns
        self._lock = threading.Lock()
        # FFmpeg reports damage (a missing header, broken macroblocks) on stderr and decodes on;
        # its messages while the file is opened and probed are taken as the verdict: one error.
        with _captured_stderr() as messages:
            try:
                cap = self._capture()
                self.native_fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
                self.n_frames, self.count_source = self._count()
                if self.n_frames > 0:
                    self.seekable = self._check_seek()
            except SequenceError as exc:
                said = messages()
                raise SequenceError(f"{exc} (FFmpeg: {said[0]!r})" if said else str(exc)) from None
            finally:
                said = messages()
        if said:
            self.release()
            more = f" (+{len(said) - 1} more)" if len(said) > 1 else ""
            raise SequenceError(f"{self.video}: damaged or truncated video: FFmpeg reports {said[0]!r}{more}")
        if self.n_frames == 0:
            raise SequenceError(f"{self.video}: the video has no decodable frames (an empty sequence)")

    # --- capture management
    def _capture(self):
        if self._cap is None or self._pid != os.getpid():
            cap = cv2.VideoCapture(self.video)
            if not cap.isOpened():
                raise SequenceError(f"{self.video}: cannot open the video (not a video, or a codec OpenCV's FFmpeg lacks)")
            self._cap, self._pid, self._pos = cap, os.getpid(), 0
        return self._cap

    def release(self) -> None:
        if self._cap is not None:
            self._cap.release()
        self._cap = None

    def _reopen(self):
        if self._cap is not None:
            self._cap.release()
        self._cap = None
        return self._capture()

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_cap"], state["_pid"], state["_lock"] = None, None, None
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._lock = threading.Lock()

    def _count(self) -> tuple[int, str]:
        cap = self._capture()
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        if n > 0:
            cap.set(cv2.CAP_PROP_POS_FRAMES, n - 1)
            last_ok = cap.read()[0]
            after_ok = cap.read()[0]
            self._reopen()
            if last_ok and not after_ok:
                return n, "container frame count (verified)"
        cap = self._reopen()
        n = 0
        while cap.grab():
            n += 1
        self._reopen()
        return n, "counted by decoding"

    def _check_seek(self) -> bool:
        m = min(self.n_frames - 1, SEEK_CHECK_FRAME)
        if m == 0:
            return True
        cap = self._reopen()
        for _ in range(m):
            cap.grab()
        ok, sequential = cap.read()
        cap.set(cv2.CAP_PROP_POS_FRAMES, m)
        ok2, seeked = cap.read()
        self._reopen()
        return bool(ok and ok2 and np.array_equal(sequential, seeked))

    # --- the FileImages interface
    def __len__(self) -> int:
        return self.n_frames

    def path(self, j: int) -> str:
        return f"{self.video}#{j}"

    def frame_id(self, j: int) -> str:
        return f"frame{j:06d}"

    def problem(self, j: int) -> str | None:
        return None  # the file was opened at open(); frames are checked when decoded

    def read(self, j: int) -> np.ndarray:
        with self._lock:
            cap = self._capture()
            if j < self._pos or j - self._pos > FORWARD_GRAB_LIMIT:
                if self.seekable:
                    cap.set(cv2.CAP_PROP_POS_FRAMES, j)
                    self._pos = j
                elif j < self._pos:
                    cap = self._reopen()
            while self._pos < j:
                if not cap.grab():
                    break
                self._pos += 1
            ok, frame = cap.read()
            self._pos = j + 1 if ok else self._pos
        if not ok or frame is None:
            raise UnreadableFrameError(f"{self.path(j)}: cannot decode video frame {j}")
        if frame.ndim == 2:
            return cv2.cvtColor(frame, cv2.COLOR_GRAY2RGB)
        return cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)

    def describe(self) -> dict:
        return {
            "video": self.video,
            "native_fps": self.native_fps,
            "frame_count_source": self.count_source,
            "random_access": "seek (verified)" if self.seekable else "sequential decode (seeking was inexact)",
        }


def is_video(path: Path) -> bool:
    return path.suffix.lower() in VIDEO_EXTENSIONS


def open_video(path: Path, desc: SequenceDescriptor, opts: SequenceOptions) -> SequenceIndex:
    if not path.is_file():
        raise SequenceError(f"{path}: video file not found")
    frames = VideoFrames(path)
    guesses = []
    for fps, source in ((opts.fps, "option fps"), (desc.fps, f"{desc.path}: fps"), (frames.native_fps, "video frame rate")):
        if fps and fps > 0:
            break
    else:
        fps, source = DEFAULT_FPS, "guess"
        guesses.append(f"the video states no frame rate; timestamps assume {DEFAULT_FPS:g} Hz")
        warn_guess(f"{path}: no frame rate in the video; assuming {DEFAULT_FPS:g} Hz")
    cam_txt = path.parent / "cam.txt"
    folder_K = [("cam.txt", read_K_file(cam_txt) if cam_txt.exists() else None)]
    sensor = resolve_sensor(opts, desc, None, folder_K, has_depth=False)
    sensor.guesses += guesses
    gt = gt_file = None
    gt_path = Path(opts.groundtruth) if opts.groundtruth else (path.parent / desc.groundtruth if desc.groundtruth else None)
    if gt_path is not None:
        if not gt_path.exists():
            raise SequenceError(f"{gt_path}: ground-truth file not found")
        gt, gt_file = read_ground_truth(gt_path, np.arange(len(frames)) / fps), str(gt_path)
    return SequenceIndex(
        format="video", path=path, name=desc.name or path.stem, timestamps=np.arange(len(frames)) / float(fps),
        images=frames, sensor=sensor, ground_truth=gt, gt_file=gt_file,
        info={"fps": float(fps), "timestamps_source": f"{source} ({float(fps):g} Hz)"},
    )
