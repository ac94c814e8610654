"""The package as a user installs it: the wheel built from this checkout holds the
shipped files, and installed into a fresh venv it runs the shipped mission and a
shipped campaign from another folder, with the checkout out of reach. The robot's
path (``harness run --driver robot``) runs on the core dependencies alone."""

from __future__ import annotations

import json
import math
import os
import shlex
import shutil
import subprocess
import sys
import sysconfig
import textwrap
import uuid
import zipfile
from dataclasses import replace
from pathlib import Path

import pytest

from harness.run_plots import PLOTS

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow           # a wheel built and installed by pip, and runs from it
# the dependencies the fresh venv borrows: this environment's own site-packages
DEPS = sysconfig.get_paths()["purelib"]
# what only simulation, plots, campaigns and tests import (pyproject.toml's extras)
NOT_CORE = ("pybullet", "pybullet_data", "eglRenderer", "matplotlib", "tqdm", "ray", "pytest", "hypothesis")


def _tracked(*tops: str) -> list[str]:
    """The checkout's files under ``tops``: tracked, or new and not ignored."""
    out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard", "--", *tops],
                         cwd=REPO, capture_output=True, check=True).stdout
    return [f for f in out.decode().split("\0") if f and (REPO / f).is_file()]


def _env() -> dict[str, str]:
    """This environment less whatever would make the checkout importable."""
    return {k: v for k, v in os.environ.items()
            if k not in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP", "PYTHONSAFEPATH", "VIRTUAL_ENV")}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel of the working tree's files (those git would commit), built in a copy (no build/ or
    egg-info left in the checkout, nothing stale from an earlier build) without
    network: setuptools comes from this environment (the [test] extra)."""
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.fail("tests/test_package.py builds the wheel from the git checkout's tracked files")
    src = tmp_path_factory.mktemp("src")
    for f in _tracked("."):
        (src / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / f, src / f)
    out = tmp_path_factory.mktemp("wheel")
    done = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
                           "--quiet", str(src), "-w", str(out)], capture_output=True, text=True, env=_env())
    assert done.returncode == 0, done.stdout + done.stderr
    (whl,) = out.glob("harness-*.whl")
    return whl


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory) -> Path:
    """A fresh venv with the wheel installed and the dependencies borrowed through a
    .pth file, which puts them after the venv's own site-packages."""
    d = tmp_path_factory.mktemp("venv")
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(d)], check=True)
    py = d / "bin" / "python"
    done = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--quiet", "--no-deps",
                           "--no-index", str(wheel)], capture_output=True, text=True, env=_env())
    assert done.returncode == 0, done.stdout + done.stderr
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()
    assert Path(site).is_relative_to(d)
    Path(site, "zz_harness_test_deps.pth").write_text(DEPS + "\n")
    return d


def _run(venv: Path, args: list[str], cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    env = _env()
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    return subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def test_wheel_holds_every_module_and_shipped_file(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    modules = [f for f in _tracked("harness", "drivers") if f.endswith(".py")]
    assert modules and not [f for f in modules if f not in names]
    shipped = _tracked("configs", "urdf")
    assert "configs/robot.dbc" in shipped and "urdf/target_aruco.png" in shipped
    assert not [f for f in shipped if f"harness/shipped/{f}" not in names]
    assert not [n for n in names if n.split("/")[0] not in ("harness", "drivers") and ".dist-info/" not in n]


def test_installed_wheel_not_the_checkout_is_what_runs(venv, tmp_path):
    probe = textwrap.dedent("""
        import json, sys
        import drivers, harness
        from harness import resources
        from harness.scenario import load_scenario, resolve_scenario
        from drivers.can.codec import Codec
        sc = load_scenario(resolve_scenario("paper"))
        print(json.dumps({"harness": harness.__file__, "drivers": drivers.__file__, "root": str(resources.ROOT),
                          "dbc": str(Codec().path), "urdf": sc.robot.urdf, "path": sys.path}))
    """)
    done = _run(venv, [str(venv / "bin" / "python"), "-c", probe], tmp_path)
    assert done.returncode == 0, done.stderr
    got = json.loads(done.stdout)
    for k in ("harness", "drivers", "root", "dbc", "urdf"):
        assert Path(got[k]).resolve().is_relative_to(venv.resolve()), (k, got[k])
        assert not Path(got[k]).resolve().is_relative_to(REPO), (k, got[k])
    assert str(REPO) not in got["path"] and "" not in got["path"][1:]
    # the borrowed dependencies come after the venv's own site-packages
    own = next(i for i, p in enumerate(got["path"]) if Path(p).resolve().is_relative_to(venv.resolve())
               and p.endswith("site-packages"))
    assert got["path"].index(DEPS) > own


def test_installed_wheel_runs_the_paper_mission_from_elsewhere(venv, tmp_path):
    out = tmp_path / "out"
    done = _run(venv, ["harness", "run", "paper", "--driver", "kinematic", "--out", str(out), "--quiet"], tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr
    assert sorted(p.name for p in (out / "plots").iterdir()) == sorted(PLOTS)     # as a user's run writes them
    s = json.loads((out / "summary.json").read_text())
    assert s["success"] is True and s["driver"] == "kinematic"
    assert Path(s["scenario_file"]).resolve().is_relative_to(venv.resolve())


def test_installed_wheel_runs_a_shipped_campaign_from_elsewhere(venv, tmp_path):
    out = tmp_path / "campaign"
    done = _run(venv, ["harness", "campaign", "isolated", "--n", "3", "--driver", "kinematic", "--workers", "1",
                       "--quiet", "--out", str(out)], tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr
    assert (out / "summary.json").is_file() and (out / "runs.csv").is_file()


ROBOT_RUN = """
import json, sys
for m in {blocked!r}:
    sys.modules[m] = None                  # importing any of them now fails
from pathlib import Path
from harness import cli, resources
from drivers.robot.fakes import FakeNodes

out = Path({out!r})
cfg = resources.path("configs")
text = (cfg / "scenarios/nominal.yaml").read_text()
text = text.replace("duration: 120.0", "duration: 3.0").replace("../", str(cfg) + "/")
scenario = out.parent / "short.yaml"
scenario.write_text(text)
with FakeNodes({channel!r}, "virtual", str(resources.path("urdf/scout.urdf")), [(0.8, 0.45, 0.3)]):
    rc = cli.main({argv!r})
print(json.dumps({{"rc": rc, "loaded": sorted(m for m in {blocked!r} if sys.modules.get(m) is not None)}}))
"""


def _near_the_goal(sc, lateral_m: float):
    """``sc`` started where its camera is at the desired pose, moved ``lateral_m`` to its left."""
    C, R = sc.desired_camera()
    theta = math.atan2(R[2, 1], R[2, 0])                  # z_C: the pan direction, pan 0
    r = sc.robot
    x = C[0] - (r.Dx + r.a) * math.cos(theta) + r.b * math.sin(theta) - lateral_m * math.sin(theta)
    y = C[1] - (r.Dx + r.a) * math.sin(theta) - r.b * math.cos(theta) + lateral_m * math.cos(theta)
    return replace(sc, start=replace(sc.start, x=x, y=y, theta=theta, pan=0.0))


@pytest.mark.pybullet
def test_robot_path_runs_on_the_core_dependencies_alone(venv, nominal, tmp_path):
    """The shipped unit's ``harness run --driver robot`` on its fakes (a video as the
    camera, the motor and sonar nodes on the in-process bus), from the installed wheel,
    with everything that only the extras bring made unimportable: a mission that
    succeeds, exit 0. The video is one view (the camera does not move with the robot),
    from 1.75 mm beside the desired pose: about 0.9 px from s* (fx 500 px x 1.75 mm at
    1 m), within success_px (1.5) and outside converged_px (0.25), so the run goes its
    3 s on the bus and succeeds. From the start pose's view no run could succeed."""
    from drivers.robot.fakes import calibration_path, record_camera_video

    video = record_camera_video(_near_the_goal(nominal, 0.00175), tmp_path / "camera.avi", frames=150)
    out = tmp_path / "robot"
    channel = f"pkg-{uuid.uuid4().hex[:6]}"
    argv = _unit_command(str(tmp_path / "short.yaml"), {"--interface": "virtual", "--channel": channel,
                         "--camera": str(video), "--calibration": str(calibration_path(video)), "--out": str(out)})
    script = ROBOT_RUN.format(blocked=NOT_CORE, out=str(out), channel=channel, argv=argv)
    done = _run(venv, [str(venv / "bin" / "python"), "-c", script], tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr
    got = json.loads(done.stdout.strip().splitlines()[-1])
    assert got["rc"] == 0 and got["loaded"] == [], (got, done.stderr)
    # the unit asks for plots (no --no-plots); the core install has no matplotlib: said in one line, not a crash
    assert "internal error" not in done.stderr
    assert done.stderr.count("plots not written: matplotlib is not installed") == 1, done.stderr
    assert not (out / "plots").exists()
    s = json.loads((out / "summary.json").read_text())
    assert s["driver"] == "robot" and s["ground_truth"] is False
    assert s["success"] is True and s["stopped_by"] == "duration"
    assert s["steps"] >= 15 and s["lost_steps"] == 0 and s["can"]["log_complete"] is True


def _unit_command(scenario: str, values: dict[str, str]) -> list[str]:
    """The shipped systemd unit's ``harness run`` arguments, exactly, with the values of
    the options in ``values`` replaced (the test's bus, camera and folder) and the
    scenario given."""
    text = (REPO / "configs/systemd/harness-robot.service").read_text().replace("\\\n", " ")
    line = next(ln for ln in text.splitlines() if ln.startswith("ExecStart="))
    words = shlex.split(line.removeprefix("ExecStart="))
    assert words[0].endswith("/harness") and words[1] == "run" and words[2] == "${HARNESS_SCENARIO}", words
    args = ["run", scenario, *words[3:]]
    for opt, value in values.items():
        assert opt in args, (opt, words)
        args[args.index(opt) + 1] = value
    return args


CORE = {"numpy", "pyyaml", "opencv-python-headless", "python-can", "cantools", "crccheck"}


def _pins() -> dict[str, str]:
    from packaging.utils import canonicalize_name

    pins = {}
    for line in (REPO / "constraints.txt").read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            name, _, version = line.partition("==")
            assert version, f"constraints.txt: {line!r} is not pinned with =="
            pins[canonicalize_name(name)] = version
    return pins


def test_the_wheels_requirements_are_the_core_and_resolve_to_the_tested_pins(wheel):
    """The robot's install (`pip install -c constraints.txt .`) gets the core only, each
    at a pinned version its requirement allows; every extra's requirement is pinned
    too; and the pins are the versions this suite runs with."""
    import importlib.metadata as md
    from email.parser import Parser

    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    meta = next(n for n in zipfile.ZipFile(wheel).namelist() if n.endswith(".dist-info/METADATA"))
    headers = Parser().parsestr(zipfile.ZipFile(wheel).read(meta).decode())
    reqs = [Requirement(r) for r in headers.get_all("Requires-Dist")]
    extras = headers.get_all("Provides-Extra")
    assert {"sim", "test", "cluster"} <= set(extras), extras
    core = {canonicalize_name(r.name) for r in reqs if r.marker is None}
    assert core == CORE, core
    pins = _pins()
    for r in reqs:
        name = canonicalize_name(r.name)
        here = r.marker is None or any(r.marker.evaluate({"extra": e}) for e in extras)
        if name == "harness" or not here:       # an extra naming another, or not for this platform
            continue
        assert name in pins, f"constraints.txt pins no version of {r.name}"
        assert r.specifier.contains(pins[name], prereleases=True), (str(r), pins[name])
        assert md.version(r.name) == pins[name], (r.name, md.version(r.name), pins[name])
