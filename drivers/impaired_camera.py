"""The camera's imperfections (harness.impairments.CameraImp), for drivers.impaired.

``CameraModel`` turns what an ideal backend senses into what the robot's camera
would give, each period:

- **calibration error**: the backend renders (or projects) with ``true_camera``,
  the scenario's intrinsics changed by the error (error = belief − truth: the true
  fx is fx / (1 + e_fx), the true cx is cx − e_cx); the detector and the controller
  keep the scenario's intrinsics and undistort with ``believed_distortion`` (the
  lens's coefficients with the k1 error added);
- **rendered sensors** (``_image``): motion blur along the image motion of the
  target during ``exposure_s``, lens distortion (OpenCV remap of the inverse map),
  the exposure/gain drift and the sensor's read + shot noise, on the luminance the
  detector reads;
- **geometric sensors** (``_features``): the matching pixel-level model of the
  marker centres the detector would report (``corner_sigma_px``).

Draws come only from the generator ``apply`` is given (the wrapper's own stream).
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

from harness import world
from harness.sensors import UNDISTORT_CRITERIA
from harness.sensors import Intrinsics

# A shorter streak is skipped: its kernel is within that of the identity, finer than
# the render's own sampling (no antialiasing: a pixel is one sample).
MIN_BLUR_PX = 0.1
LEVELS = np.arange(256.0)     # the 8-bit levels, for the drift's look-up table
NOISE_PAD = 64          # the noise bank's margin: each frame reads it at one of 65² offsets, either sign
# The board as the renderer lights it (gray DN of a paper-mission frame, EGL and
# TinyRenderer alike): the markers' black and the board's lit grey around them.
MARKER_DARK_DN = 0.0
MARKER_LIGHT_DN = 132.0
# The detector's spread against the image noise (harness.perception.target.TargetDetector,
# fitted to its marker centres on noisy synthetic boards: 80 draws at each of six
# marker widths, 16-100 px, and four read noises, 2-16 DN; the robust std, 1.4826 ×
# MAD): σ_centre = DETECTOR_GAIN · (σ_noise / contrast) · (32 px / marker)^0.8 for
# markers of 32 px and wider (within 20 % at every point); narrower ones go through
# the detector's upsampled passes and spread SMALL_MARKER_GAIN · σ_noise / contrast,
# at most SMALL_MARKER_MAX_PX. tests/test_impaired_camera.py re-measures it.
DETECTOR_GAIN = 2.5
SMALL_MARKER_GAIN = 10.0
SMALL_MARKER_MAX_PX = 0.5
MARKER_OF_SPACING = 0.8     # a marker's side over the target points' spacing (harness.board)


def corner_sigma_px(read_dn: float, gain: float, brightness: float, marker_px, width_px) -> np.ndarray:
    """The std (px, per image axis) of a marker centre the detector reports, for a
    marker ``marker_px`` wide whose edges are ``width_px`` wide across that axis
    (1 + the blur's extent along it).

    σ_noise is the read + shot noise at the edge's mid level and the contrast the
    board's, both times the drift's brightness; the gain over σ_noise / contrast is
    the detector's, measured (DETECTOR_GAIN). The blur's factor √width is derived, not
    measured: an edge rising by C over w px, sampled along n px with white noise σ,
    locates to var = σ²·w / (C²·n) (its Fisher information: n·w samples of slope
    C/w, each of variance σ²), so a blur of w px widens the spread by √w."""
    c = brightness * (MARKER_LIGHT_DN - MARKER_DARK_DN)
    mid = brightness * 0.5 * (MARKER_LIGHT_DN + MARKER_DARK_DN)
    ratio = math.sqrt(read_dn ** 2 + gain * mid) / c
    marker = np.asarray(marker_px, float)
    big = DETECTOR_GAIN * ratio * (32.0 / np.maximum(marker, 32.0)) ** 0.8
    small = np.minimum(SMALL_MARKER_GAIN * ratio, SMALL_MARKER_MAX_PX)
    return np.where(marker >= 32.0, big, small) * np.sqrt(np.asarray(width_px, float))


def camera_matrix(c) -> np.ndarray:
    return np.array([[c.fx, 0.0, c.cx], [0.0, c.fy, c.cy], [0.0, 0.0, 1.0]])


def distort_points(px: np.ndarray, K: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Pinhole pixels (n, 2) → where the lens ``d`` (OpenCV's k1, k2, p1, p2, k3) puts them."""
    x = (px[:, 0] - K[0, 2]) / K[0, 0]
    y = (px[:, 1] - K[1, 2]) / K[1, 1]
    k1, k2, p1, p2, k3 = d
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return world.columns(K[0, 0] * xd + K[0, 2], K[1, 1] * yd + K[1, 2])


def distortion_maps(cv2, K: np.ndarray, d: np.ndarray, width: int, height: int):
    """cv2.remap's maps (fixed point) that turn a pinhole image into the lens's: for
    each pixel of the distorted image, the pinhole pixel it sees (the lens's
    inverse, iterated to 1e-6 of a normalised unit: OpenCV's initUndistortRectifyMap
    gives the other direction)."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    pts = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-9)
    src = cv2.undistortPoints(pts, K, d, P=K, criteria=crit).reshape(height, width, 2).astype(np.float32)
    return cv2.convertMaps(src[..., 0], src[..., 1], cv2.CV_16SC2)


def padded_maps(cv2, map1: np.ndarray, map2: np.ndarray, width: int, height: int):
    """``distortion_maps``' fixed-point maps with every sample clamped into the image,
    for a source padded by one column and one row (whose pixels get weight 0): the
    same bytes as BORDER_REPLICATE on the unpadded image (a sample off the image
    reads its edge pixel, the weights sum exactly: 1/32 px steps of a 2^15 scale),
    all on remap's inner path (with a webcam's barrel many pixels see beyond the
    render, and would take remap's per-pixel border path)."""
    tab = cv2.INTER_TAB_SIZE
    x = map1[..., 0].astype(np.int32) * tab + (map2 & (tab - 1))
    y = map1[..., 1].astype(np.int32) * tab + (map2 >> int(round(math.log2(tab))))
    np.clip(x, 0, (width - 1) * tab, out=x)
    np.clip(y, 0, (height - 1) * tab, out=y)
    m1 = np.stack([x // tab, y // tab], axis=-1).astype(np.int16)
    m2 = ((y % tab) * tab + x % tab).astype(np.uint16)
    return m1, m2


_LENS_MAPS: dict = {}       # padded_maps by (K, lens, size): the last few lenses of this process
LENS_MAPS_KEPT = 4


def lens_maps(cv2, K: np.ndarray, d: np.ndarray, width: int, height: int):
    """padded_maps of the lens, built once per lens in a process (undistortPoints of
    every pixel, on a run's first rendered frame: the runs of one scenario share it)."""
    key = (tuple(np.asarray(K, float).ravel()), tuple(np.asarray(d, float).ravel()), int(width), int(height))
    maps = _LENS_MAPS.get(key)
    if maps is None:
        maps = padded_maps(cv2, *distortion_maps(cv2, K, d, width, height), width, height)
        for m in maps:
            m.flags.writeable = False
        while len(_LENS_MAPS) >= LENS_MAPS_KEPT:
            _LENS_MAPS.pop(next(iter(_LENS_MAPS)))
        _LENS_MAPS[key] = maps
    return maps


def blur_kernel(m: np.ndarray) -> tuple[np.ndarray, tuple[int, int]]:
    """(kernel, anchor) for cv2.filter2D that averages the image over the offsets
    α·m, α in [0, 1]: a scene point the sensor sees at p at the end of the exposure
    was at p − m at its start (m = p(t) − p(t − exposure)), so the pixel x collects
    what is now at x + α·m. Dense samples of the segment, splatted bilinearly (the
    kernel's centroid is m/2 exactly)."""
    mu, mv = float(m[0]), float(m[1])
    n = int(math.ceil(4 * math.hypot(mu, mv))) + 2
    lo_u, lo_v = math.floor(min(0.0, mu)), math.floor(min(0.0, mv))
    k = np.zeros((math.floor(max(0.0, mv)) - lo_v + 2, math.floor(max(0.0, mu)) - lo_u + 2), np.float64)
    alpha = (np.arange(n) + 0.5) / n
    cu, cv = alpha * mu - lo_u, alpha * mv - lo_v
    iu, iv = np.floor(cu).astype(int), np.floor(cv).astype(int)
    fu, fv = cu - iu, cv - iv
    for du, dv, w in ((0, 0, (1 - fu) * (1 - fv)), (1, 0, fu * (1 - fv)), (0, 1, (1 - fu) * fv), (1, 1, fu * fv)):
        np.add.at(k, (iv + dv, iu + du), w / n)
    return k.astype(np.float32), (-lo_u, -lo_v)


def _gray_into(cv2, image: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """harness.pixels.to_gray, written into ``dst`` (the same bytes)."""
    from harness.pixels import rgba_parent
    if image.ndim != 3:
        np.copyto(dst, image)
        return dst
    rgba = rgba_parent(image)
    if rgba is not None:
        return cv2.cvtColor(rgba, cv2.COLOR_RGBA2GRAY, dst=dst)
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY, dst=dst)


class CameraModel:
    """harness.impairments.CameraImp for one run (drivers.impaired)."""

    def __init__(self, cfg, scenario):
        import cv2

        self.cv2 = cv2
        self.cfg = cfg
        cam, e = scenario.camera, cfg.calibration_error
        self.true_camera = Intrinsics(fx=cam.fx / (1 + e.fx), fy=cam.fy / (1 + e.fy), cx=cam.cx - e.cx_px,
                                     cy=cam.cy - e.cy_px, width=cam.width, height=cam.height)
        self.K_true, self.K_believed = camera_matrix(self.true_camera), camera_matrix(cam)
        self.lens = np.asarray(cfg.distortion, float)
        self.lensed = bool(np.any(self.lens != 0))
        believed = self.lens + np.array([e.k1, 0.0, 0.0, 0.0, 0.0])
        self.believed_distortion = believed if np.any(believed != 0) else None
        self.noisy = cfg.read_noise_dn > 0 or cfg.shot_noise_gain > 0
        # the noise's std per 8-bit level: read noise and shot noise (variance = gain × signal)
        self.std_lut = np.sqrt(cfg.read_noise_dn ** 2 + cfg.shot_noise_gain * np.arange(256.0)).astype(np.float32)
        self.target_size = scenario.target.size
        # the image motion's constants (Scenario.points and .geometry build anew on each call)
        self.points, self.geometry = scenario.points, scenario.geometry
        self.camera_height = scenario.robot.camera_height
        self.brightness = 1.0
        self.t_last: float | None = None
        self.maps = None        # the lens's remap (padded_maps), built on the first rendered frame
        self.bank = None        # N(0, 1) noise, drawn on the first rendered frame
        self.buffers = None     # the frame's work buffers, allocated on the first rendered frame

    # -- each period ------------------------------------------------------------------
    def apply(self, obs, driver, rng):
        """``obs`` as the robot's camera would give it (its cost: the ``camera_model`` stage)."""
        t0 = time.perf_counter()
        self._drift(obs.t, rng)
        if obs.image is not None:
            obs = replace(obs, image=self._image(obs.image, driver, rng))
        elif obs.features is not None:
            obs = replace(obs, features=self._features(obs.features, driver, rng))
        driver.stages.add("camera_model", time.perf_counter() - t0)
        return obs

    def _drift(self, t: float, rng) -> None:
        """The exposure/gain control's brightness: a random walk of its logarithm, of
        std ``gain_drift`` per √s."""
        dt = 0.0 if self.t_last is None else t - self.t_last
        self.t_last = t
        if self.cfg.gain_drift > 0 and dt > 0:
            self.brightness *= math.exp(self.cfg.gain_drift * math.sqrt(dt) * float(rng.standard_normal()))

    def image_motion(self, driver) -> np.ndarray:
        """(4, 2): each target point's true pixel now minus at the exposure's start,
        from two exact projections with the true camera; the plant's (v, ω, ϖ) of its
        last step run backwards over the exposure. NaN rows for points behind the camera."""
        inner = driver.inner
        # the plant's pose: the backend's cheap accessor where it has one (PyBullet's
        # ground truth also measures every obstacle's contacts and clearance)
        gt = inner.plant_state() if hasattr(inner, "plant_state") else inner.ground_truth()
        st = world.RobotState(gt.x, gt.y, gt.theta, gt.theta_pl - gt.theta)
        v, omega, varpi = (float(x) for x in driver.applied)
        before = world.integrate(st, v, omega, varpi, -self.cfg.exposure_s)
        return self._pixels(st) - self._pixels(before)

    def taught(self, C: np.ndarray, R: np.ndarray) -> np.ndarray:
        """(4, 2): the pixels the detector reports, noise aside, with the camera at
        (C, R): the true camera's projection through the lens, undistorted with the
        calibration's belief (what ``_features`` gives a still camera)."""
        p = self._project(C, R)
        if self.lensed:
            p = distort_points(p, self.K_true, self.lens)
        return self._believed(p)

    def _project(self, C: np.ndarray, R: np.ndarray) -> np.ndarray:
        """(4, 2): the target points' true pixels, pinhole, with the camera at (C, R); NaN
        rows for points behind it."""
        c = self.true_camera
        X, Y, z = world.project(self.points, C, R)
        px = world.columns(c.cx - c.fx * Y, c.cy + c.fy * X)
        px[~(z > 0)] = np.nan
        return px

    def _believed(self, p: np.ndarray) -> np.ndarray:
        """Pixels undistorted with the calibration's belief, as the detector does."""
        if self.believed_distortion is None:
            return p
        return self.cv2.undistortImagePoints(p.reshape(-1, 1, 2), self.K_believed, self.believed_distortion,
                                             criteria=UNDISTORT_CRITERIA).reshape(-1, 2).astype(float)

    def _pixels(self, st) -> np.ndarray:
        g = self.geometry
        return self._project(*world.camera_pose(st, g.Dx, g.a, g.b, self.camera_height))

    # -- rendered sensors --------------------------------------------------------------
    def _image(self, image: np.ndarray, driver, rng) -> np.ndarray:
        """The camera's image: blurred, through the lens, drifted and noisy. A monochrome
        sensor's (the luminance the detector reads, in all three channels): the
        detector reads nothing else, and a colour pipeline would triple the work. Each
        step writes into a buffer of the run's (no frame-sized temporaries); only the
        RGB frame returned is new."""
        cv2 = self.cv2
        H, W = image.shape[:2]
        b = self._buffers(H, W)
        kernel = None
        if self.cfg.exposure_s > 0 and np.any(driver.applied != 0):      # a still plant: no streak
            m = self.image_motion(driver)
            finite = np.isfinite(m).all(axis=1)
            if finite.any():
                mean = m.mean(axis=0) if finite.all() else np.nanmean(m, axis=0)
                if math.hypot(*mean) > MIN_BLUR_PX:
                    kernel = blur_kernel(mean)
        # the stages' buffers: gray → (blur) → (the lens's padded source) → out
        lens_in = b["padded"][:H, :W] if self.lensed else b["out"]
        gray = _gray_into(cv2, image, b["gray"] if kernel is not None else lens_in)
        if kernel is not None:
            k, anchor = kernel
            cv2.filter2D(gray, -1, k, dst=lens_in, anchor=anchor, borderType=cv2.BORDER_REPLICATE)
        if self.lensed:
            if self.maps is None:
                self.maps = lens_maps(cv2, self.K_true, self.lens, self.true_camera.width, self.true_camera.height)
            # outside the render's field (barrel lenses see more) its edge pixels repeat
            cv2.remap(b["padded"], *self.maps, cv2.INTER_LINEAR, dst=b["out"], borderMode=cv2.BORDER_REPLICATE)
        g = self._expose(b["out"], rng, out=b["out"])
        # RGB as the renderer gives it, a view of an RGBA frame (a new one each period):
        # the detector's gray and the video's BGR then read it on their fast path
        return cv2.cvtColor(g, cv2.COLOR_GRAY2RGBA)[..., :3]

    def _buffers(self, H: int, W: int) -> dict:
        b = self.buffers
        if b is None or b["out"].shape != (H, W):
            b = self.buffers = {
                "gray": np.empty((H, W), np.uint8),
                # the lens's source, one column and row wider (padded_maps: they get weight 0)
                "padded": np.zeros((H + 1, W + 1), np.uint8),
                "out": np.empty((H, W), np.uint8),
                "std": np.empty((H, W), np.float32),
                "noise": np.empty((H, W), np.float32),
            }
        return b

    def _expose(self, g: np.ndarray, rng, out: np.ndarray | None = None) -> np.ndarray:
        """The drift's brightness, then read + shot noise, quantised to 8 bits (0..255):
        a new image, or written into ``out`` (which may be ``g``)."""
        cv2 = self.cv2
        if self.brightness != 1.0:
            lut = np.clip(np.rint(self.brightness * LEVELS), 0, 255).astype(np.uint8)
            g = cv2.LUT(g, lut, dst=out)
        if not self.noisy:
            if out is None or g is out:
                return g
            np.copyto(out, g)
            return out
        H, W = g.shape
        if self.bank is None:
            self.bank = rng.standard_normal((H + NOISE_PAD, W + NOISE_PAD), dtype=np.float32)
        oy, ox, sign = (int(x) for x in rng.integers(0, (NOISE_PAD + 1, NOISE_PAD + 1, 2)))
        b = self.buffers if out is not None and self.buffers is not None else None
        if b is None or b["std"].shape != (H, W):
            b = {"std": None, "noise": None}
        std = cv2.LUT(g, self.std_lut, dst=b["std"])
        noise = cv2.multiply(std, self.bank[oy:oy + H, ox:ox + W], dst=b["noise"], scale=1.0 if sign else -1.0)
        return cv2.add(g, noise, dst=out, dtype=cv2.CV_8U)

    # -- geometric sensors -------------------------------------------------------------
    def _features(self, f, driver, rng):
        """The marker centres the detector would report: at mid-exposure, through the
        lens, with the image noise's localisation error (``corner_sigma_px``), then
        undistorted with the calibration's belief, as the detector does."""
        cfg = self.cfg
        px = np.array(f.points_px, float)
        seen = np.isfinite(px).all(axis=1)
        if not seen.any():
            return f
        m = self.image_motion(driver)[seen] if cfg.exposure_s > 0 else np.zeros((int(seen.sum()), 2))
        m = np.nan_to_num(m)
        p = px[seen] - 0.5 * m          # a blurred marker's corners sit at its mid-exposure position
        if self.lensed:
            p = distort_points(p, self.K_true, self.lens)
        if self.noisy:
            marker = self.K_true[0, 0] * MARKER_OF_SPACING * self.target_size / np.asarray(f.depths, float)[seen]
            sd = corner_sigma_px(cfg.read_noise_dn, cfg.shot_noise_gain, self.brightness, marker[:, None],
                                 1.0 + np.abs(m))
            p = p + sd * rng.standard_normal(p.shape)
        px[seen] = self._believed(p)
        return replace(f, points_px=px)


def taught_features(scenario) -> tuple[np.ndarray, np.ndarray]:
    """eq. 2's s* (X*, Y*) taught by showing: what the scenario's camera, impaired as
    its ``impairments.camera`` says, measures at the desired pose, in the calibration's
    (believed) normalised coordinates. Servoing to it brings the camera to the desired
    pose whatever the calibration's error; s* projected through the believed camera
    (``Scenario.s_star``) brings it where the error puts it (eq. 5's sensitivity)."""
    cam = scenario.camera
    px = CameraModel(scenario.impairments.camera, scenario).taught(*scenario.desired_camera())
    return (px[:, 1] - cam.cy) / cam.fy, (cam.cx - px[:, 0]) / cam.fx
