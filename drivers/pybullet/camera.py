"""Pinhole camera rendered by PyBullet with a projection built from the intrinsics.

OpenCV pixel convention: pixel (i, j) has its centre at u = i, v = j, so a point
projecting to u = cx + fx·x/z lands on column cx + fx·x/z. OpenGL puts pixel
centres at i + 0.5, hence the half-pixel shift in ``projection_matrix``.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os

import numpy as np

from drivers.pybullet import shadow

NEAR = 0.05
FAR = 30.0
# A low light: the EGL renderer's shadow-map pass costs in proportion to the floor
# area the light sees, and a grazing light sees less of it than one from above.
LIGHT_DIRECTION = (1.0, 0.4, 0.03)


def projection_matrix(intr, near: float = NEAR, far: float = FAR) -> list[float]:
    """Column-major OpenGL projection whose image is exactly the pinhole (fx, fy, cx, cy)."""
    w, h = intr.width, intr.height
    cx, cy = intr.cx + 0.5, intr.cy + 0.5
    P = np.array([
        [2 * intr.fx / w, 0.0, 1.0 - 2 * cx / w, 0.0],
        [0.0, 2 * intr.fy / h, 2 * cy / h - 1.0, 0.0],
        [0.0, 0.0, -(far + near) / (far - near), -2 * far * near / (far - near)],
        [0.0, 0.0, -1.0, 0.0],
    ])
    return P.T.reshape(-1).tolist()


def view_matrix(C: np.ndarray, R: np.ndarray) -> list[float]:
    """Column-major OpenGL view matrix for an optical centre C and R whose rows are
    x_C (down), y_C (left), z_C (forward) in world coordinates."""
    gl = np.array([-R[1], -R[0], -R[2]])      # OpenGL camera: x right, y up, looking along −z
    V = np.eye(4)
    V[:3, :3] = gl
    V[:3, 3] = -gl @ C
    return V.T.reshape(-1).tolist()


def linear_depth(buf: np.ndarray, near: float = NEAR, far: float = FAR) -> np.ndarray:
    """Depth-buffer values in [0, 1] → distance along the optical axis (m):
    far·near / (far − (far − near)·b), as A / (B − b) in place (two passes)."""
    out = np.subtract(np.float32(far / (far - near)), buf, dtype=np.float32)
    return np.divide(np.float32(far * near / (far - near)), out, out=out)


class LinearDepth:
    """The linear depth image (m) of a depth buffer, computed for the pixels read:
    indexing linearises just that slice, with the same float32 arithmetic as
    ``linear_depth`` on the whole image (perception reads two dozen rows and a patch
    of it, so linearising the rest would be wasted work). ``np.asarray`` gives the
    whole image."""

    def __init__(self, buf: np.ndarray, near: float = NEAR, far: float = FAR):
        self.buf, self.near, self.far = buf, near, far
        self.shape = buf.shape
        self.dtype = np.dtype(np.float32)

    def __getitem__(self, idx):
        part = self.buf[idx]
        if np.ndim(part) == 0:
            return linear_depth(np.array([part], np.float32), self.near, self.far)[0]
        return linear_depth(part, self.near, self.far)

    def median(self, idx) -> float:
        """``harness.perception.occluder._median(self[idx])`` without linearising the slice: the
        linearisation is monotone (non-decreasing, in float32 too, as rounding is), so
        the slice's middle values are the raw buffer's middle values linearised, and a
        partition of the raw values selects them."""
        a = self.buf[idx]
        sz = a.size
        kth = [sz // 2 - 1, sz // 2, -1] if sz % 2 == 0 else [(sz - 1) // 2, -1]
        part = linear_depth(np.partition(a, kth, axis=None)[kth], self.near, self.far)
        if np.isnan(part[-1]):
            return float(part[-1])
        return float(np.mean(part[:2] if sz % 2 == 0 else part[:1]))

    def __array__(self, dtype=None, copy=None):
        out = linear_depth(self.buf, self.near, self.far)
        return out if dtype is None else out.astype(dtype)


def _c_flush() -> None:
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass


@contextlib.contextmanager
def quiet_stdout(fds: tuple[int, ...] = (1, 2)):
    """PyBullet's C code (import banner, URDF merging, the EGL plugin) prints on the
    process's stdout/stderr; keep the CLI's output clean. C stdio buffers are
    flushed inside, so buffered chatter does not escape after the fds come back."""
    _c_flush()
    try:
        saved = [os.dup(fd) for fd in fds]
    except OSError:
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            for fd in fds:
                os.dup2(null.fileno(), fd)
            yield
            _c_flush()
    finally:
        for fd, old in zip(fds, saved):
            os.dup2(old, fd)
            os.close(old)


class Renderer:
    """EGL (hardware OpenGL: Mesa llvmpipe on a CPU, a GPU elsewhere) when its plugin
    loads, TinyRenderer otherwise."""

    def __init__(self, p, cid: int, prefer_egl: bool = True, gui: bool = False):
        self.p, self.cid = p, cid
        self.plugin = -1
        self.name = "tinyrenderer"
        self.reason = "EGL not requested"
        self.origin: str | None = None           # the EGL plugin's file
        self._shadow_flag = None                 # the EGL plugin's shadow-map switch, where it is set
        self._shadow_want = 1                    # the plugin's default: the pass on
        if gui:                       # the GUI has its own OpenGL context
            self.name, self.reason = "gui-opengl", "GUI mode renders with its window's OpenGL"
            self.flag = p.ER_BULLET_HARDWARE_OPENGL
            self._first = 0
            return
        if prefer_egl:
            # the plugin's file, found without importing it
            spec = importlib.util.find_spec("eglRenderer")
            if spec is None or not spec.has_location or spec.origin is None:
                self.reason = "the eglRenderer module is not installed with pybullet"
            else:
                with quiet_stdout():
                    self.plugin = p.loadPlugin(spec.origin, "_eglRendererPlugin", physicsClientId=cid)
                if self.plugin >= 0:
                    self.name = "egl"
                    self.reason = "eglRenderer plugin loaded"
                    self.origin = spec.origin
                    # the flag is one per process: where another renderer set it, this one sets it back
                    self._shadow_flag = shadow.located(spec.origin)
                else:
                    self.reason = "eglRenderer plugin failed to load (no EGL/Mesa libraries?)"
        self.flag = p.ER_BULLET_HARDWARE_OPENGL if self.plugin >= 0 else p.ER_TINY_RENDERER
        self._first = 0

    def set_shadow_pass(self, mode: str) -> str:
        """The EGL renderer's shadow-map pass (``drivers.pybullet.shadow``): ``on``;
        ``off`` (ShadowPassUnavailable where this PyBullet build cannot switch it);
        ``auto``: off where it can be switched, else on. Returns what it does, with
        the reason when ``auto`` left it on. Other renderers have no such pass."""
        if mode not in shadow.MODES:
            raise ValueError(f"shadow pass must be auto, on or off, not {mode!r}")
        if self.origin is None:
            return self.shadow_pass
        try:
            self._shadow_flag = shadow.flag(self.origin)
        except shadow.ShadowPassUnavailable as exc:
            if mode == "off":
                raise
            self._shadow_flag, self._shadow_want = None, 1           # left as the plugin has it: on
            return "on" if mode == "on" else f"on (it cannot be switched off here: {exc})"
        self._shadow_want = int(mode == "on")
        return self.shadow_pass

    @property
    def shadow_pass(self) -> str:
        """What this renderer does: ``none`` (TinyRenderer, the GUI), ``on`` or ``off``."""
        if self.origin is None:
            return "none"
        return "on" if self._shadow_want else "off"

    def render(self, intr, C, R, proj: list[float]) -> tuple[np.ndarray, np.ndarray]:
        """(RGB uint8 H×W×3, depth buffer float H×W in [0, 1])."""
        p = self.p
        if self._shadow_flag is not None:
            # the switch is the plugin's, one per process: set for this renderer's frame
            self._shadow_flag.value = self._shadow_want
        with quiet_stdout() if self._first < 3 else contextlib.nullcontext():     # the plugin's banner
            _, _, rgba, depth, _ = p.getCameraImage(
                intr.width, intr.height, viewMatrix=view_matrix(C, R), projectionMatrix=proj, renderer=self.flag,
                shadow=0, lightDirection=LIGHT_DIRECTION, flags=p.ER_NO_SEGMENTATION_MASK, physicsClientId=self.cid)
        self._first += 1
        rgba = np.asarray(rgba, np.uint8).reshape(intr.height, intr.width, 4)
        depth = np.asarray(depth, np.float32).reshape(intr.height, intr.width)
        return rgba[:, :, :3], depth

    def close(self) -> None:
        if self.plugin >= 0:
            try:
                with quiet_stdout():
                    self.p.unloadPlugin(self.plugin, physicsClientId=self.cid)
            except Exception:   # the client may already be gone
                pass
            self.plugin = -1
