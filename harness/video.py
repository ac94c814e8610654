"""``camera.mp4``: the rendered view with what the controller saw drawn on it.

Green: detected target points; magenta squares: points the controller estimated
while hidden (occlusion accept/both), with the estimate's age; red crosses: s*; yellow: occluder borders with the
D−/D0/D+ bands beside them; blue: the security envelopes Ξ− (d−), ξ0 (d0), Ξ+ (d+)
of the obstacle model, drawn on the floor. Written to a temporary file and renamed
when complete, so a run never leaves half a video under the final name. The
frames are encoded in a thread of the recorder's own (``Encoder``).
"""

from __future__ import annotations

import math
import os
import queue
import threading
from pathlib import Path

import numpy as np

from harness import world
from harness.pixels import to_bgr

# frames waiting for the encoder at most (1 MB each at 640×480): a loop that
# outruns the encoder waits for it rather than holding the run in memory
ENCODER_QUEUE = 4


class Encoder:
    """``writer.write`` (a cv2.VideoWriter) in a thread of its own, the frames in the
    order given. OpenCV releases the GIL while it encodes, so the loop goes on
    meanwhile; a full queue makes ``write`` wait.
    The first exception the writer raises is raised again by the next ``write`` or
    by ``close``; the frames after it are dropped."""

    def __init__(self, writer, depth: int = ENCODER_QUEUE, name: str = "video encoder"):
        self.writer = writer
        self.frames: queue.Queue = queue.Queue(depth)
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while (img := self.frames.get()) is not None:
            if self.error is None:
                try:
                    self.writer.write(img)
                except BaseException as exc:         # raised in the loop's thread, not lost here
                    self.error = exc

    def _raise(self) -> None:
        if self.error is not None:
            raise OSError(f"the video encoder failed: {type(self.error).__name__}: {self.error}") from self.error

    def write(self, img: np.ndarray) -> None:
        self._raise()
        self.frames.put(img)

    def close(self) -> None:
        """Every frame queued encoded, the thread ended and the writer released."""
        if self.thread.is_alive():
            self.frames.put(None)
            self.thread.join()
        self.writer.release()
        self._raise()


class VideoRecorder:
    def __init__(self, path: Path, sc, u_star: np.ndarray, v_star: np.ndarray):
        import cv2

        self.cv2 = cv2
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp.mp4")
        self.sc = sc
        self.intr = sc.camera
        self.star = np.column_stack([u_star, v_star])
        fps = 1.0 / sc.Ts
        writer = cv2.VideoWriter(str(self.tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps,
                                 (self.intr.width, self.intr.height))
        if not writer.isOpened():
            raise OSError(f"{self.path}: OpenCV cannot open an mp4v video writer")
        self.writer = Encoder(writer)
        self.frames = 0
        c = sc.control
        self.envelopes = ((c.d_minus, (255, 120, 0)), (c.d_0, (255, 200, 0)), (c.d_plus, (255, 240, 160)))
        self.bands = (c.D_minus, c.D_0, c.D_plus)

    def _floor_circle(self, obs, centre_r, radius) -> np.ndarray | None:
        """A circle on the floor (robot frame) → pixel polyline, from the camera the
        controller knows (geometry + pan encoder)."""
        r = self.sc.robot
        C, R = world.camera_pose(world.RobotState(0.0, 0.0, 0.0, obs.phi), r.Dx, r.a, r.b, r.camera_height)
        a = np.linspace(0, 2 * math.pi, 73)
        pts = np.column_stack([centre_r[0] + radius * np.cos(a), centre_r[1] + radius * np.sin(a), np.zeros_like(a)])
        X, Y, z = world.project(pts, C, R)
        ok = z > 0.1
        if ok.sum() < 2:
            return None
        u, v = self.intr.to_pixels(X[ok], Y[ok])
        return np.column_stack([u, v])

    def add(self, obs, seen, out) -> None:
        """One frame: ``obs``'s image with what perception found (``seen``, a
        ``harness.perception.Percept``) and the controller's state drawn on it."""
        cv2 = self.cv2
        if obs.image is None:
            return
        sonar_centre = seen.sonar.centre if seen.sonar is not None else None
        img = to_bgr(cv2, obs.image)            # a new image: the encoder's thread owns it
        H = self.intr.height
        # every obstacle perceived (the closest first: its centre is the sonar fit's)
        for i, ob in enumerate(seen.obstacles or ((seen.obstacle,) if seen.obstacle is not None else ())):
            if not (math.isfinite(ob.radius) and ob.sigma > 0):
                continue
            if i == 0 and sonar_centre is not None:
                centre = sonar_centre
            else:
                k = ob.d_av + ob.radius
                centre = (-k * math.cos(ob.normal_angle), -k * math.sin(ob.normal_angle))
            for d, col in self.envelopes:
                poly = self._floor_circle(obs, centre, ob.radius + d)
                if poly is not None:
                    cv2.polylines(img, [np.round(poly).astype(np.int32)], False, col, 1, cv2.LINE_AA)
        if seen.occluder is not None:
            o = seen.occluder
            for u in (o.u_left, o.u_right):
                cv2.line(img, (int(round(u)), 0), (int(round(u)), H - 1), (0, 230, 255), 2)
            for D, w in zip(self.bands, (1, 1, 1)):
                for u in (o.u_left - D, o.u_right + D):
                    cv2.line(img, (int(round(u)), 0), (int(round(u)), 12), (0, 230, 255), w)
        for u, v in self.star:
            cv2.drawMarker(img, (int(round(u)), int(round(v))), (0, 0, 255), cv2.MARKER_CROSS, 10, 1)
        if seen.features is not None:
            for u, v in seen.features.points_px:
                if math.isfinite(u) and math.isfinite(v):
                    cv2.circle(img, (int(round(u)), int(round(v))), 4, (0, 220, 0), 1, cv2.LINE_AA)
        self._estimated(img, out)
        cv2.putText(img, f"t={obs.t:6.2f}s  mu_oa={out.mu_oa:.2f}  mu_ob={out.mu_ob:.2f}", (8, H - 10),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.5, (20, 20, 20), 1, cv2.LINE_AA)
        self.writer.write(img)
        self.frames += 1

    def _estimated(self, img: np.ndarray, out) -> None:
        """The estimated points in their own colour, each with its age (s)."""
        if out.estimated is None or out.X_used is None or not out.estimated.any():
            return
        cv2 = self.cv2
        us, vs = self.intr.to_pixels(out.X_used, out.Y_used)
        for u, v, e, a in zip(us, vs, out.estimated, out.age_s):
            if e and math.isfinite(u) and math.isfinite(v) and abs(u) < 1e5 and abs(v) < 1e5:
                p = (int(round(u)), int(round(v)))
                cv2.drawMarker(img, p, (255, 0, 255), cv2.MARKER_SQUARE, 9, 1, cv2.LINE_AA)
                cv2.putText(img, f"{a:.1f}s", (p[0] + 6, p[1] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                            (255, 0, 255), 1, cv2.LINE_AA)

    def close(self, keep: bool = True) -> None:
        try:
            self.writer.close()
        except BaseException:
            self._finish(False)         # a video the encoder failed in is not kept
            raise
        self._finish(keep)

    def _finish(self, keep: bool) -> None:
        if keep and self.frames:
            os.replace(self.tmp, self.path)
        elif self.tmp.exists():
            self.tmp.unlink()


class VideoTap:
    """The loop's observer that writes camera.mp4: opened on the first camera image
    (a backend without one writes no video), with what perception found drawn on it. The video is an output, not part of the
    mission: where its encoder fails, the run goes on without it and ``error`` says
    why (the summary's warnings)."""

    def __init__(self, path: Path, sc, u_star: np.ndarray, v_star: np.ndarray):
        self.path, self.sc, self.star = Path(path), sc, (u_star, v_star)
        self.rec: VideoRecorder | None = None
        self.kept = False
        self.error: str | None = None

    @property
    def frames(self) -> int:
        return self.rec.frames if self.rec is not None else 0

    def __call__(self, obs, seen, inp, out, gt) -> None:
        if obs.image is None or self.error is not None:
            return
        if self.rec is None:
            self.rec = VideoRecorder(self.path, self.sc, *self.star)
        try:
            self.rec.add(obs, seen, out)
        except OSError as exc:
            self.close(exc)

    def close(self, failed: OSError | None = None) -> None:
        """The video kept, or (``failed``: the encoder's error in the loop) removed."""
        if self.rec is None or self.error is not None:
            return
        try:
            self.rec.close(keep=failed is None)
        except OSError as exc:
            failed = failed or exc      # after a failed add, the encoder's close raises it again
        if failed is not None:
            self.error = f"{self.path.name} not written: {failed}"
        else:
            self.kept = self.rec.frames > 0
