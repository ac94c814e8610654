"""The loop leaves the robot commanded to zero, however it ends; real-time
deadline accounting."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.kinematic import KinematicDriver
from harness.loop import run_loop
from harness.run import make_controller


class Recording(KinematicDriver):
    name = "recording"

    def _on_configure(self):
        super()._on_configure()
        self.writes = []

    def _write(self, cmd):
        self.writes.append(cmd)
        super()._write(cmd)


class Exploding:
    """A controller that fails at step ``at``."""

    def __init__(self, inner, at, exc):
        self.inner, self.at, self.exc, self.n = inner, at, exc, 0
        self.prev_command = np.zeros(3)

    def step(self, inp):
        self.n += 1
        if self.n == self.at:
            raise self.exc
        return self.inner.step(inp)


def _is_zero(c):
    return (c.v, c.omega, c.varpi) == (0.0, 0.0, 0.0)


def test_normal_end_commands_zero(nominal):
    with Recording(nominal) as d:
        stats = run_loop(d, make_controller(nominal), nominal.camera, nominal.Ts, 20)
        assert stats.steps == 20 and stats.final_zero_sent
        assert not _is_zero(d.writes[-2])     # it was moving
        assert _is_zero(d.writes[-1])


@pytest.mark.parametrize("exc", [RuntimeError("boom"), KeyboardInterrupt()])
def test_exception_still_commands_zero(nominal, exc):
    with Recording(nominal) as d:
        with pytest.raises(type(exc)):
            run_loop(d, Exploding(make_controller(nominal), 10, exc), nominal.camera, nominal.Ts, 50)
        assert len(d.writes) == 10
        assert _is_zero(d.writes[-1])


class FakeRealtime(KinematicDriver):
    name = "fake-rt"
    simulated = False


def test_realtime_loop_sleeps_to_absolute_deadlines_and_counts_misses(nominal):
    now = [100.0]
    slept = []
    work = iter([0.01, 0.01, 0.30, 0.01, 0.01, 0.01] + [0.01] * 10)

    def clock():
        now[0] += next(work)       # time spent in read/control/write
        return now[0]

    def sleep(dt):
        slept.append(dt)
        now[0] += dt

    with FakeRealtime(nominal) as d:
        stats = run_loop(d, make_controller(nominal), nominal.camera, 0.15, 6, clock=clock, sleep=sleep)
    assert stats.steps == 6
    assert stats.deadline_misses == 1
    assert stats.max_overrun_s == pytest.approx(0.15, abs=1e-9)
    assert all(s > 0 for s in slept)


@pytest.mark.slow
def test_a_loop_too_slow_for_its_period_says_so(tmp_path, capsys):
    """Every period 50 ms late: the run ends stopped_by overrun (not a control
    failure), the warnings and the final line say how late."""
    import json

    import yaml

    from harness import cli
    from harness.scenario import SCENARIO_DIR

    doc = yaml.safe_load((SCENARIO_DIR / "paper.yaml").read_text())
    doc.update(duration=1.5, robot=str(SCENARIO_DIR.parent / "robot.yaml"),
               control=str(SCENARIO_DIR.parent / "controller.yaml"))
    (tmp_path / "slow.yaml").write_text(yaml.safe_dump(doc))
    rc = cli.main(["run", str(tmp_path / "slow.yaml"), "--driver", "tests.fake_drivers:SlowRealtimeDriver",
                   "--out", str(tmp_path / "out"), "--quiet", "--no-video", "--no-plots"])
    out, err = capsys.readouterr()
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert rc == 1 and not s["success"] and s["stopped_by"] == "overrun"
    assert s["deadline_misses"] >= s["steps"] - 2 and s["max_overrun_ms"] >= 40
    assert any("missed" in w and "deadlines" in w for w in s["warnings"])
    final = next(line for line in out.splitlines() if line.startswith("FAILURE"))
    assert "deadline misses" in final and "stopped by overrun" in final
    assert "warning: the loop missed" in err
