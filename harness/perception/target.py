"""The target's four points from a camera image: each the centre of its own ArUco
marker of the board (``harness.board``; a NaN row while that marker is not found),
and their depths from one PnP pose of the planar board."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from harness.messages import TargetFeatures
from harness.pixels import rgba_parent, to_gray
from harness.sensors import UNDISTORT_CRITERIA, Intrinsics, camera_matrix


class _Found(NamedTuple):
    """Markers of the board found in an image: the target points they carry,
    ascending, and their corners, (n, 4, 2) image pixels (None when none is)."""

    points: list[int]
    corners: np.ndarray | None

    def merge(self, other: "_Found") -> "_Found":
        """These markers, and those only ``other`` found."""
        if other.corners is None:
            return self
        if self.corners is None:
            return other
        extra = [k for k, i in enumerate(other.points) if i not in self.points]
        if not extra:
            return self
        points = self.points + [other.points[k] for k in extra]
        order = sorted(range(len(points)), key=points.__getitem__)
        return _Found([points[k] for k in order], np.concatenate([self.corners, other.corners[extra]])[order])


_NOTHING = _Found([], None)


def _widest(c: np.ndarray) -> float:
    """The widest marker's extent along u (px) among corners ``c`` (n, 4, 2)."""
    u = c[..., 0]
    return float((u.max(axis=1) - u.min(axis=1)).max())


SMALL_MARKER_PX = 32      # markers last seen narrower than this are searched for upsampled too


class TargetDetector:
    """The board of ``harness.board``: four ArUco markers, marker ``layout.ids[i]``
    centred on target point i (top-left, top-right, bottom-right, bottom-left as the
    viewer sees them, the order of ``harness.world.target_points``). Each marker is
    found on its own: point i is the intersection of marker i's diagonals (its 4
    sub-pixel corners), a NaN row while marker i is not found; depths from one pose
    of the planar board fitted to every corner found."""

    def __init__(self, intr: Intrinsics, size: float, distortion=None, layout=None):
        import cv2

        from harness import board

        self.cv2 = cv2
        self.intr = intr
        self.K = camera_matrix(intr)
        # a real lens: corners are found in the raw image, then undistorted to the
        # pinhole pixels the controller's (X, Y) assume
        d = np.zeros(5) if distortion is None else np.asarray(distortion, float).reshape(-1)
        self.distortion = d if np.any(d != 0) else None
        self.dist = np.zeros(5)
        self.layout = board.layout() if layout is None else layout
        self._centres = board.diagonal_centres          # looked up once, not per frame
        self.point_of = {m: i for i, m in enumerate(self.layout.ids)}     # marker id → target point
        self.obj_corners = self.layout.object_corners(size)               # (4, 4, 3) m, board frame
        self.obj_centres = self.layout.object_centres(size)               # (4, 3): the target points
        h = 0.5 * self.layout.marker_side * size                          # one marker, for IPPE_SQUARE
        self.obj_square = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
        # the board's reach from any of its markers, in marker sides: where the others can be
        self.reach = 1.0 / self.layout.marker_side
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        params.cornerRefinementWinSize = 3
        params.cornerRefinementMaxIterations = 50
        params.cornerRefinementMinAccuracy = 0.01
        dic = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.layout.dictionary))
        self.detector = cv2.aruco.ArucoDetector(dic, params)
        # One adaptive-threshold window (3 px) first, ArUco's three (3, 13, 23) only
        # where it finds nothing: one window is cheaper, and it keeps a cylinder's
        # edge apart from the marker's border, which the wider windows merge into one
        # contour, bending a corner by pixels. The three windows are for images (a real
        # camera's lighting) that one window misses.
        self.detectors = (self._one_window(dic, params, 3), self.detector)
        self._one = self.detectors[0]
        self._one_params = self._one.getDetectorParameters()
        self._default_perimeter_rate = self._perimeter_rate = self._one_params.minMarkerPerimeterRate
        # Upsampled ×2 (far markers, a cell 2-3 px), each pass adds the markers the one
        # before missed: a 7 px window (about the 3 px one at the finer scale), then the
        # three. At that scale the 3 px window alone misses most far markers, and the 7 px
        # window and the three each find far markers the other misses.
        self.double_detectors = (self._one_window(dic, params, 7), self.detector)
        self.last = _NOTHING                     # the markers last found (raw pixels): where to look
        self.last_size: float | None = None      # the widest marker last detected (px), kept while lost

    def _min_perimeter(self, rate: float) -> None:
        """The one-window detector's ``minMarkerPerimeterRate``: ``rate`` of the
        image's larger side, ArUco's default (0.03) when that is larger."""
        rate = max(rate, self._default_perimeter_rate)
        if rate != self._perimeter_rate:
            self._one_params.minMarkerPerimeterRate = self._perimeter_rate = rate
            self._one.setDetectorParameters(self._one_params)

    def _one_window(self, dic, params, win: int):
        """An ArUco detector with ``params``' corner refinement and one adaptive-threshold
        window of ``win`` px."""
        one = self.cv2.aruco.DetectorParameters()
        for k in ("cornerRefinementMethod", "cornerRefinementWinSize", "cornerRefinementMaxIterations",
                  "cornerRefinementMinAccuracy"):
            setattr(one, k, getattr(params, k))
        one.adaptiveThreshWinSizeMin = one.adaptiveThreshWinSizeMax = win
        return self.cv2.aruco.ArucoDetector(dic, one)

    def _find(self, pix: np.ndarray, u0: int = 0, v0: int = 0, half: bool = False,
              double: bool = False, min_perimeter: float = 0.0) -> _Found:
        """The board's markers in ``pix`` (RGBA, RGB or gray; offset by u0, v0).
        ``half``: detect at half resolution (large markers: a quarter of the work),
        then refine the corners at full resolution. ``double``: detect in the image
        upsampled ×2 (markers of ~16-18 px, 3 px a cell, whose cells the renderer's
        sampling can blur into their neighbours). ``min_perimeter`` (px): the
        one-window detector skips smaller contours (ArUco's default otherwise)."""
        cv2 = self.cv2
        gray = to_gray(cv2, pix)
        if half:
            small = cv2.resize(gray, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
            min_perimeter *= 0.5
        elif double:
            small = cv2.resize(gray, None, fx=2.0, fy=2.0, interpolation=cv2.INTER_CUBIC)
        else:
            small = gray
        self._min_perimeter(min_perimeter / max(small.shape))
        found: dict[int, np.ndarray] = {}       # point → its marker's (1, 4, 2) corners
        for detector in self.double_detectors if double else self.detectors:
            corners, ids, _ = detector.detectMarkers(small)
            if ids is not None:
                for c, m in zip(corners, ids.ravel().tolist()):
                    i = self.point_of.get(m)
                    if i is not None and i not in found:
                        found[i] = c
            if len(found) == len(self.point_of) or (found and not double):
                break
        if not found:
            return _NOTHING
        keys = sorted(found)
        c = np.concatenate([found[i] for i in keys])                # (n, 4, 2) float32
        if half:
            c = (c + 0.5) * 2.0 - 0.5             # pixel centres at integers at both scales
            crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 0.01)
            c = cv2.cornerSubPix(gray, c.reshape(-1, 1, 2), (5, 5), (-1, -1), crit).reshape(-1, 4, 2)
        elif double:
            c = (c + 0.5) * 0.5 - 0.5             # refined by ArUco at the finer scale already
        return _Found(keys, c.astype(float) + (u0, v0))

    @staticmethod
    def _window(c: np.ndarray, pad: float, W: int, H: int) -> tuple[int, int, int, int]:
        """The box (u0, v0, u1, v1) around corners ``c`` (n, 4, 2), ``pad`` px wider,
        within the image."""
        u, v = c[..., 0], c[..., 1]
        return (int(max(u.min() - pad, 0)), int(max(v.min() - pad, 0)),
                int(min(u.max() + pad, W)), int(min(v.max() + pad, H)))

    def _reach_window(self, found: _Found, W: int, H: int) -> tuple[int, int, int, int]:
        """Where the board's other markers can be, given those found (the whole image
        when none is): the board reaches ``reach`` marker sides beyond any of its
        markers, with half as much again for perspective."""
        if found.corners is None:
            return 0, 0, W, H
        return self._window(found.corners, 1.5 * self.reach * _widest(found.corners) + 8, W, H)

    def _search(self, image: np.ndarray) -> _Found:
        """First a window enclosing every marker last seen (they move a few pixels a
        period); where some marker is not found, the part of the image the board can
        reach from those found (the whole image when none is); and, the markers not
        seen yet or last seen small, that part upsampled ×2."""
        H, W = image.shape[:2]
        rgba = rgba_parent(image)     # the renderer's RGBA buffer: to gray without a copy
        pix = image if rgba is None else rgba
        found = _NOTHING
        if self.last.corners is not None:
            size = self.last_size
            u0, v0, u1, v1 = self._window(self.last.corners, 0.3 * size + 16, W, H)
            if u1 - u0 < W or v1 - v0 < H:
                # the board's markers are about as wide as last period: contours of
                # less than 1.5 × that perimeter are their cells (a 2×2-cell patch is
                # 1.33), not worth decoding; a marker missed goes to the passes below
                found = self._find(pix[v0:v1, u0:u1], u0, v0, half=size > 90, min_perimeter=1.5 * size)
                if size > 90 and found.corners is not None and _widest(found.corners) <= 90:
                    # shrunk at once (the window's half resolution is for large markers
                    # only: a small one's corners refined there drift by pixels)
                    found = self._find(pix[v0:v1, u0:u1], u0, v0)
        if len(found.points) < 4:
            u0, v0, u1, v1 = self._reach_window(found, W, H)
            side = 0.0 if found.corners is None else _widest(found.corners)
            found = found.merge(self._find(pix[v0:v1, u0:u1], u0, v0, min_perimeter=1.5 * side))
        if len(found.points) < 4 and (self.last_size is None or self.last_size < SMALL_MARKER_PX):
            u0, v0, u1, v1 = self._reach_window(found, W, H)
            found = found.merge(self._find(pix[v0:v1, u0:u1], u0, v0, double=True))
        return found

    def detect(self, image: np.ndarray) -> TargetFeatures | None:
        """The 4 points (NaN rows for markers not found) and their depths, or None when
        no marker of the board is found."""
        found = self._search(image)
        self.last = found
        if found.corners is None:
            return None
        self.last_size = _widest(found.corners)
        cv2 = self.cv2
        keys = found.points
        px = found.corners.reshape(-1, 2)                                   # (4n, 2) raw pixels
        if self.distortion is not None:
            px = cv2.undistortImagePoints(px.reshape(-1, 1, 2), self.K, self.distortion,
                                          criteria=UNDISTORT_CRITERIA).reshape(-1, 2).astype(float)
        centres = self._centres(px.reshape(-1, 4, 2))
        if len(keys) == 1:
            # one marker: IPPE_SQUARE on its corners, then its centre is the board point
            ok, rvec, tvec = cv2.solvePnP(self.obj_square, px, self.K, self.dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
            origin = self.obj_centres[keys[0]]
        else:
            obj = self.obj_corners[keys].reshape(-1, 3)
            ok, rvec, tvec = cv2.solvePnP(obj, px, self.K, self.dist, flags=cv2.SOLVEPNP_IPPE)
            origin = np.zeros(3)
        if not ok:
            return None
        Rm, _ = cv2.Rodrigues(rvec)
        depths = np.full(4, np.nan)
        depths[keys] = ((self.obj_centres[keys] - origin) @ Rm.T + tvec.reshape(1, 3))[:, 2]
        points = np.full((4, 2), np.nan)
        points[keys] = centres
        return TargetFeatures(points, depths)
