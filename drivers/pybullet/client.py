"""The PyBullet connection a campaign worker keeps across runs, and the cylinder
meshes the world is built of (each an OBJ file of its own, as PyBullet's renderers
cache meshes by file name)."""

from __future__ import annotations

import atexit
import contextlib
import itertools
import math
import shutil
import tempfile
from pathlib import Path

import numpy as np

from drivers.errors import DriverConfigurationError
from drivers.pybullet.camera import quiet_stdout


_MESHES = itertools.count()
_MESH_DIR: Path | None = None


@contextlib.contextmanager
def cylinder_mesh(radius: float, height: float):
    """The OBJ file of a cylinder of this size for one visual shape, removed once the
    shape is made (PyBullet has read it), in a directory of this process's own that
    goes at exit. Each shape gets a name never used before in the process: PyBullet's
    renderers cache a mesh by its file name (a second size under one name is drawn
    at the first one's), and the EGL renderer draws the target board untextured once a
    mesh file has served two shapes."""
    global _MESH_DIR
    if _MESH_DIR is None:
        _MESH_DIR = Path(tempfile.mkdtemp(prefix="harness-meshes-"))
        atexit.register(shutil.rmtree, _MESH_DIR, True)
    path = _MESH_DIR / f"cylinder-{next(_MESHES)}.obj"
    try:
        path.write_text(cylinder_obj(radius, height))
        yield path
    finally:
        with contextlib.suppress(OSError):
            path.unlink()


CYLINDER_SIDES = 128     # the silhouette within r (1 − cos(π/128)) = 3e-4 r of the true circle's


def cylinder_obj(radius: float, height: float, n: int = CYLINDER_SIDES) -> str:
    """Wavefront OBJ text of a closed cylinder centred on the origin, axis z: ``n`` side
    quads with radial normals and two capping fans, counter-clockwise seen from
    outside, every vertex on the true circle."""
    a = 2.0 * math.pi * np.arange(n) / n
    x, y, h = radius * np.cos(a), radius * np.sin(a), 0.5 * height
    v = [f"v {x[k]:.9f} {y[k]:.9f} {z:.9f}" for z in (-h, h) for k in range(n)]
    v += [f"v 0 0 {-h:.9f}", f"v 0 0 {h:.9f}"]
    vn = [f"vn {math.cos(t):.9f} {math.sin(t):.9f} 0" for t in a] + ["vn 0 0 -1", "vn 0 0 1"]
    f = []
    for k in range(n):                     # OBJ indices from 1: bottom ring 1..n, top n+1..2n
        b0, b1, t0, t1 = k + 1, (k + 1) % n + 1, n + k + 1, n + (k + 1) % n + 1
        f += [f"f {b0}//{k + 1} {b1}//{b1} {t1}//{b1}", f"f {b0}//{k + 1} {t1}//{b1} {t0}//{k + 1}"]
        f += [f"f {2 * n + 1}//{n + 1} {b1}//{n + 1} {b0}//{n + 1}", f"f {2 * n + 2}//{n + 2} {t0}//{n + 2} {t1}//{n + 2}"]
    return "\n".join(v + vn + f) + "\n"


class PyBulletClient:
    """A DIRECT connection kept across runs (a campaign worker holds one): each run
    resets the simulation instead of reconnecting, and the renderer (the EGL plugin)
    is loaded once. Pass it as the ``client`` option; the driver leaves it open.

    Every ``recycle_after`` runs the connection is closed and opened afresh: the EGL
    plugin keeps each run's decoded board texture (``loadTexture``) after
    ``resetSimulation``, which a fresh connection frees (``harness bench
    --worker-memory`` measures a rendered worker's growth with and without it).
    A run sees the same world either way: each starts from ``resetSimulation``."""

    RECYCLE_AFTER = 10        # runs; not every run: a reconnect loads the EGL plugin again

    def __init__(self, recycle_after: int = RECYCLE_AFTER):
        if recycle_after < 1:
            raise ValueError(f"recycle_after must be >= 1, got {recycle_after}")
        self.p = None
        self.cid = None
        self.renderers: dict[str, object] = {}
        self.recycle_after = recycle_after
        self.runs = 0             # on the current connection
        self.connections = 0

    def connect(self) -> int:
        """The connection for the next run (a fresh one every ``recycle_after`` runs)."""
        if self.cid is not None and self.runs >= self.recycle_after:
            self.close()
        if self.cid is None:
            self.runs = 0
            self.connections += 1
            with quiet_stdout():
                import pybullet as p
            self.p = p
            self.cid = p.connect(p.DIRECT)
            if self.cid < 0:
                raise DriverConfigurationError("pybullet: could not connect")
        self.runs += 1
        return self.cid

    def renderer(self, want: str):
        if want not in self.renderers:
            from drivers.pybullet.camera import Renderer
            self.renderers[want] = Renderer(self.p, self.cid, prefer_egl=want != "tiny")
        return self.renderers[want]

    def close(self) -> None:
        if self.cid is not None:
            for r in self.renderers.values():
                r.close()
            self.renderers.clear()
            with quiet_stdout():                 # the EGL plugin says goodbye on stdout
                self.p.disconnect(physicsClientId=self.cid)
            self.cid = None
