"""The robot's camera: calibrated intrinsics from a file, frames through OpenCV
``VideoCapture`` (a device index, a device path, a stream URL, or a recorded video
file that plays in real time, as the camera would)."""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drivers.errors import DriverConfigurationError, DriverOperationError, DriverTimeoutError


@dataclass(frozen=True)
class Calibration:
    """Pinhole intrinsics and distortion, as OpenCV's camera calibration writes them."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    dist: np.ndarray
    path: str


def load_calibration(path: str | Path) -> Calibration:
    """Read an OpenCV FileStorage file (YAML/XML/JSON) with ``camera_matrix`` (3×3),
    ``distortion_coefficients`` (4, 5, 8, 12 or 14 values; optional, zero when left
    out), ``image_width`` and ``image_height``: the format of OpenCV's calibration
    tools. Errors name the file, the key and the reason."""
    import cv2

    p = Path(path)
    if not p.is_file():
        raise DriverConfigurationError(f"{p}: camera calibration file not found")
    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
        ok = fs.isOpened()
    except (cv2.error, SystemError) as exc:
        raise DriverConfigurationError(f"{p}: not a readable OpenCV calibration file: "
                                       f"{str(exc).strip().splitlines()[-1]}") from None
    if not ok:
        raise DriverConfigurationError(f"{p}: not a readable OpenCV calibration file")
    try:
        def node(key: str, required: bool = True):
            n = fs.getNode(key)
            if n.empty() or n.isNone():
                if required:
                    raise DriverConfigurationError(f"{p}: {key}: missing")
                return None
            return n

        K = node("camera_matrix").mat()
        if K is None or K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise DriverConfigurationError(f"{p}: camera_matrix: must be a finite 3x3 matrix")
        if abs(K[0, 1]) > 1e-9 or np.any(np.abs(K[2] - [0, 0, 1]) > 1e-9) or abs(K[1, 0]) > 1e-9:
            raise DriverConfigurationError(f"{p}: camera_matrix: must be [[fx 0 cx] [0 fy cy] [0 0 1]] (no skew)")
        d = node("distortion_coefficients", required=False)
        dist = np.zeros(5) if d is None else d.mat()
        if dist is None or dist.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(dist)):
            raise DriverConfigurationError(f"{p}: distortion_coefficients: must be 4, 5, 8, 12 or 14 finite values")
        size = []
        for key in ("image_width", "image_height"):
            v = node(key).real()
            if not (v > 0 and float(v).is_integer()):
                raise DriverConfigurationError(f"{p}: {key}: must be a positive whole number of pixels, not {v}")
            size.append(int(v))
    finally:
        fs.release()
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    if not (fx > 0 and fy > 0):
        raise DriverConfigurationError(f"{p}: camera_matrix: fx and fy must be > 0 (got {fx}, {fy})")
    if not (0 <= cx <= size[0] and 0 <= cy <= size[1]):
        raise DriverConfigurationError(f"{p}: camera_matrix: principal point ({cx}, {cy}) outside the "
                                       f"{size[0]}x{size[1]} image")
    return Calibration(fx, fy, cx, cy, size[0], size[1], dist.reshape(-1).astype(float), str(p))


def write_calibration(path: str | Path, cal_K: np.ndarray, dist, width: int, height: int) -> None:
    """The same format, for tools and tests (written whole, then renamed)."""
    import os

    import cv2

    p = Path(path)
    tmp = p.with_name(f".{p.name}.tmp{p.suffix}")
    fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", int(width))
    fs.write("image_height", int(height))
    fs.write("camera_matrix", np.asarray(cal_K, float))
    fs.write("distortion_coefficients", np.asarray(dist, float).reshape(1, -1))
    fs.release()
    os.replace(tmp, p)


def _source(spec) -> int | str:
    """``0`` or ``"0"`` → device index 0; anything else is a path or URL."""
    if isinstance(spec, int):
        return spec
    s = str(spec)
    return int(s) if s.isdigit() else s


class CameraStream:
    """Frames grabbed on a thread, so a read gets the newest frame without waiting
    for the next exposure. A file plays at its own frame rate (a live camera's
    timing) from ``start``; its end is the camera going silent."""

    def __init__(self, spec, width: int, height: int):
        self.spec = spec
        self.source = _source(spec)
        self.width, self.height = width, height
        self.cap = None
        self.frame: np.ndarray | None = None
        self.stamp: float | None = None
        self.frames = 0
        self.error: str | None = None
        self.ended = False
        self._lock = threading.Lock()
        self._new = threading.Condition(self._lock)
        self._stop = threading.Event()
        self._play = threading.Event()
        self._thread: threading.Thread | None = None

    def open(self) -> None:
        import cv2

        self.is_file = isinstance(self.source, str) and Path(self.source).exists()
        if isinstance(self.source, str) and not self.is_file and "://" not in self.source \
                and not self.source.startswith("/dev/"):
            raise DriverConfigurationError(f"camera {self.spec!r}: no such file, device or URL")
        cap = cv2.VideoCapture(self.source)
        if not cap.isOpened():
            raise DriverConfigurationError(f"camera {self.spec!r}: OpenCV VideoCapture cannot open it")
        if not self.is_file:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
            cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        fps = cap.get(cv2.CAP_PROP_FPS)
        self.fps = float(fps) if fps and math.isfinite(fps) and fps > 0 else 30.0
        self.cap = cap
        self._thread = threading.Thread(target=self._run, daemon=True, name="camera")
        self._thread.start()

    def _run(self) -> None:
        import cv2

        period = 1.0 / self.fps
        if self.is_file:                          # a recording starts playing when the run starts
            while not self._play.wait(0.05):
                if self._stop.is_set():
                    return
        t_next = time.monotonic()
        while not self._stop.is_set():
            ok, bgr = self.cap.read()
            if not ok:
                with self._lock:
                    self.ended = True
                    self._new.notify_all()
                return
            if bgr.shape[1] != self.width or bgr.shape[0] != self.height:
                with self._lock:
                    self.error = (f"camera {self.spec!r} gives {bgr.shape[1]}x{bgr.shape[0]} frames, the "
                                  f"calibration is for {self.width}x{self.height}")
                    self._new.notify_all()
                return
            if self.is_file:                      # real-time playback
                t_next += period
                delay = t_next - time.monotonic()
                if delay > 0:
                    if self._stop.wait(delay):
                        return
                else:
                    t_next = time.monotonic()
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            with self._lock:
                self.frame, self.stamp = rgb, time.monotonic()
                self.frames += 1
                self._new.notify_all()

    def start(self) -> None:
        """Start a recording's playback (a live camera streams from ``open``)."""
        self._play.set()

    def latest(self, timeout_s: float) -> tuple[np.ndarray, float]:
        """The newest frame and its time; waits for the first one. A frame older
        than ``timeout_s`` is a camera that stopped: an error, not a stale image."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while self.frame is None and self.error is None and not self.ended:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._new.wait(left)
            if self.error is not None:
                raise DriverOperationError(self.error)
            now = time.monotonic()
            if self.frame is None or now - self.stamp > timeout_s:
                why = "the stream ended" if self.ended else "no frame"
                age = "never" if self.stamp is None else f"{now - self.stamp:.2f} s ago"
                raise DriverTimeoutError(f"camera {self.spec!r}: {why} (last frame {age})")
            return self.frame, self.stamp

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        if self.cap is not None:
            self.cap.release()
            self.cap = None
