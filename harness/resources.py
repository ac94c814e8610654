"""The files the package ships: the DBC, the URDF and its assets, the robot, controller
and camera configs, the scenarios, campaign families and systemd units.

They live in the repository's top-level ``configs/`` and ``urdf/``. The wheel carries
the two folders as package data, ``harness/shipped/configs`` and
``harness/shipped/urdf`` (see pyproject.toml), so the layout below the root is the
same in a checkout and in an installed wheel, and the relative references between
the files (a scenario's ``robot: ../robot.yaml``, robot.yaml's
``urdf: ../urdf/scout.urdf``) resolve in both.

``path("configs/robot.dbc")`` is a real filesystem path: PyBullet and cantools open
files by name, and a config names its neighbours by relative path.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path, PurePosixPath

TOPS = ("configs", "urdf")
SHIPPED = "shipped"


def _root() -> Path:
    """The folder holding ``configs/`` and ``urdf/``: ``harness/shipped`` in an
    installed wheel, the checkout (the folder above ``harness/``) otherwise."""
    pkg = resources.files("harness")
    if not isinstance(pkg, Path):
        # a zipped install: the files have no names PyBullet or a relative include could use
        raise RuntimeError(f"harness is installed as {pkg!r}: install it unpacked (pip install) to use its files")
    for cand in (pkg / SHIPPED, pkg.parent):
        if all((cand / top).is_dir() for top in TOPS):
            return cand.resolve()
    raise FileNotFoundError(f"{pkg}: neither {pkg / SHIPPED} (an installed wheel) nor {pkg.parent} (a checkout) "
                            f"holds {' and '.join(t + '/' for t in TOPS)}; reinstall the package")


ROOT = _root()


def path(name: str) -> Path:
    """The real path of a shipped file or folder, named as in the repository
    (``configs/robot.dbc``, ``urdf/scout.urdf``, ``configs/scenarios``). It need not
    exist: the caller reports a missing file in its own terms."""
    rel = PurePosixPath(name)
    if rel.is_absolute() or ".." in rel.parts or not rel.parts or rel.parts[0] not in TOPS:
        raise ValueError(f"{name!r}: a shipped file is named relative to the root, under {' or '.join(TOPS)}")
    return ROOT.joinpath(*rel.parts)
