"""camera.mp4's encoder thread and its colour conversion (harness.video)."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from harness.perception import Percept
from harness.pixels import to_bgr
from harness.scenario import REPO, load_scenario
from harness.video import ENCODER_QUEUE, Encoder, VideoRecorder


def _frames(n: int, seed: int = 0) -> list[np.ndarray]:
    """Frames an encoder has to work on: smooth blobs that move, on noise."""
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur(rng.integers(0, 256, (480, 640, 3), dtype=np.uint8), (0, 0), 4)
    out = []
    for i in range(n):
        f = np.roll(base, 7 * i, axis=1).copy()
        cv2.circle(f, (50 + 9 * i, 240), 40, (20, 200, 90), -1)
        out.append(f)
    return out


class _Writer:
    """A VideoWriter's two calls, recorded; ``fail_at``: the write that raises;
    ``gate``: every write waits for it."""

    def __init__(self, fail_at: int | None = None, gate: threading.Event | None = None):
        self.written: list[int] = []
        self.released_after: int | None = None
        self.fail_at, self.gate = fail_at, gate

    def write(self, img):
        if self.gate is not None:
            self.gate.wait()
        if len(self.written) == self.fail_at:
            raise RuntimeError("disk full")
        self.written.append(int(img[0, 0, 0]))

    def release(self):
        self.released_after = len(self.written)


def _marked(k: int) -> np.ndarray:
    return np.full((2, 2, 3), k, np.uint8)


def test_to_bgr_is_the_channels_reversed():
    rng = np.random.default_rng(3)
    rgba = rng.integers(0, 256, (48, 64, 4), dtype=np.uint8)
    for image in (rgba[:, :, :3], np.ascontiguousarray(rgba[:, :, :3]), rgba[5:40, 3:50, :3]):
        out = to_bgr(cv2, image)
        assert out.flags.c_contiguous and out.shape == image.shape
        assert np.array_equal(out, image[:, :, ::-1])
        assert not np.shares_memory(out, rgba)          # the encoder's thread owns what it gets


def test_the_thread_writes_the_bytes_a_direct_writer_writes(tmp_path):
    frames = _frames(25)
    fourcc = cv2.VideoWriter_fourcc(*"mp4v")
    direct = cv2.VideoWriter(str(tmp_path / "direct.mp4"), fourcc, 6.67, (640, 480))
    for f in frames:
        direct.write(f)
    direct.release()
    enc = Encoder(cv2.VideoWriter(str(tmp_path / "thread.mp4"), fourcc, 6.67, (640, 480)))
    for f in frames:
        enc.write(f)
    enc.close()
    assert not enc.thread.is_alive()
    assert (tmp_path / "direct.mp4").read_bytes() == (tmp_path / "thread.mp4").read_bytes()
    cap = cv2.VideoCapture(str(tmp_path / "thread.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 25
    # and it holds those frames, in order: each decoded one nearest its own (mp4v is lossy)
    decoded = [cap.read()[1] for _ in frames]
    for i, d in enumerate(decoded):
        assert d is not None and d.shape == frames[i].shape
        assert min(range(len(frames)), key=lambda j: cv2.norm(d, frames[j], cv2.NORM_L1)) == i


def test_close_writes_every_queued_frame_before_the_release():
    gate = threading.Event()
    w = _Writer(gate=gate)
    enc = Encoder(w)
    for k in range(ENCODER_QUEUE):
        enc.write(_marked(k))
    threading.Timer(0.05, gate.set).start()
    enc.close()
    assert w.written == list(range(ENCODER_QUEUE)) and w.released_after == ENCODER_QUEUE


def test_a_full_queue_makes_the_loop_wait():
    gate = threading.Event()
    enc = Encoder(_Writer(gate=gate))
    # one frame held by the blocked writer, ENCODER_QUEUE waiting: the next put blocks
    for k in range(ENCODER_QUEUE + 1):
        enc.write(_marked(k))
        time.sleep(0.01)
    done = threading.Event()
    t = threading.Thread(target=lambda: (enc.write(_marked(99)), done.set()))
    t.start()
    assert not done.wait(0.2)
    gate.set()
    assert done.wait(5.0)
    enc.close()


def test_a_writer_error_reaches_the_loop_and_later_frames_are_dropped():
    w = _Writer(fail_at=2)
    enc = Encoder(w)
    with pytest.raises(OSError, match="RuntimeError: disk full"):
        for k in range(200):
            enc.write(_marked(k))
            time.sleep(0.002)
    with pytest.raises(OSError, match="disk full"):
        enc.close()
    assert w.written == [0, 1] and w.released_after == 2
    assert not enc.thread.is_alive()


def test_a_failed_encoder_leaves_no_video(tmp_path):
    sc = load_scenario(REPO / "configs/scenarios/paper.yaml")
    rec = VideoRecorder(tmp_path / "camera.mp4", sc, np.zeros(4), np.zeros(4))
    rec.writer.close()                      # the real writer's file, left as a temporary
    rec.writer = Encoder(_Writer(fail_at=0))
    obs = SimpleNamespace(image=_frames(1)[0], t=0.0, phi=0.0)
    out = SimpleNamespace(mu_oa=0.0, mu_ob=0.0, estimated=None, X_used=None, Y_used=None)
    rec.add(obs, Percept(), out)
    with pytest.raises(OSError, match="disk full"):
        rec.close()
    assert not (tmp_path / "camera.mp4").exists() and not rec.tmp.exists()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.pybullet
def test_a_run_whose_encoder_fails_keeps_everything_else(tmp_path, monkeypatch):
    """The video is an output: a rendered run whose encoder fails at its fourth frame
    runs to its end, writes its trace and summary, and says why it has no video."""
    from dataclasses import replace

    import harness.video as video
    from harness.run import run_scenario

    real_init = video.Encoder.__init__

    class Failing:
        def __init__(self, writer):
            self.writer, self.n = writer, 0

        def write(self, img):
            self.n += 1
            if self.n == 4:
                raise RuntimeError("codec gone")
            self.writer.write(img)

        def release(self):
            self.writer.release()

    monkeypatch.setattr(video.Encoder, "__init__", lambda self, w, *a, **k: real_init(self, Failing(w), *a, **k))
    sc = replace(load_scenario(REPO / "configs/scenarios/paper.yaml"), duration=1.5)
    s = run_scenario(sc, "pybullet", tmp_path, plots=False, driver_options={"sensors": "rendered"})
    assert s["stopped_by"] == "duration" and s["steps"] == sc.n_steps > 4
    assert s["video"] is None
    assert [w for w in s["warnings"] if "camera.mp4 not written" in w and "codec gone" in w]
    rows = (tmp_path / "trace.csv").read_text().splitlines()
    assert len(rows) == 1 + s["steps"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json", "trace.csv"]
