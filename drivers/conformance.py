"""``check_driver``: the driver protocol's conformance checks, for the author of a
backend (as Gymnasium ships ``check_env``). The project runs the same checks,
unchanged, against every registered backend (tests/test_drivers_conformance.py).

    from drivers.conformance import check_driver
    check_driver(lambda sc: MyDriver(sc, port="/dev/ttyUSB0"))

``make(scenario)`` returns a new, unconfigured driver of the backend for a scenario.
Each check is a small function named for the rule it holds the backend to; a
failure raises ``ConformanceError`` naming the check and what it saw.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Callable

import numpy as np

from drivers.base import Command, Driver
from drivers.errors import DriverStateError


class ConformanceError(AssertionError):
    """A backend broke a rule of the driver protocol; ``check`` names the rule."""

    def __init__(self, check: str, what: str):
        self.check = check
        super().__init__(f"{check}: {what}")


def _expect(ok: bool, check: str, what: str) -> None:
    if not ok:
        raise ConformanceError(check, what)


def _raises(check: str, what: str, fn, *args, match: str | None = None) -> None:
    try:
        fn(*args)
    except DriverStateError as exc:
        _expect(match is None or match in str(exc), check, f"{what}: the DriverStateError does not say {match!r}")
        return
    raise ConformanceError(check, f"{what}: no DriverStateError")


def _period(d: Driver, Ts: float) -> None:
    """One period: advanced on a simulator, slept through on the wall clock."""
    if d.simulated:
        d.advance(Ts)
    else:
        time.sleep(Ts)


def io_only_when_active(make, sc) -> None:
    """read/write before activate, and configure twice, are DriverStateErrors."""
    d = make(sc)
    try:
        _raises("io_only_when_active", "write() unconfigured", d.write, Command.zero())
        _raises("io_only_when_active", "read() unconfigured", d.read)
        d.configure()
        _raises("io_only_when_active", "write() inactive", d.write, Command(0.1, 0.0, 0.0), match="activate")
        _raises("io_only_when_active", "configure() twice", d.configure)
    finally:
        d.close()


def reads_are_finite_and_time_stamped(make, sc, perception) -> None:
    """Through ``perception`` (``harness.perception.Perception.for_run``), each read
    yields the 4 target points with finite t, φ, l and depths; stamps increase, by Ts
    exactly on a simulator."""
    name = "reads_are_finite_and_time_stamped"
    with make(sc) as d:
        perceive = perception(sc, d)
        stamps = []
        for _ in range(5):
            obs = d.read()
            seen, inp = perceive(obs)
            nums = [obs.t, obs.phi, obs.l] + ([x for x in obs.features.depths if math.isfinite(x)]
                                               if obs.features is not None else [])
            _expect(all(math.isfinite(v) for v in nums), name, f"a non-finite number in t, φ, l or depths: {nums}")
            _expect(seen.features is not None and seen.features.points_px.shape == (4, 2), name,
                    "no (4, 2) target points perceived")
            _expect(bool(np.all(np.isfinite(inp.X)) and np.all(np.isfinite(inp.Y)) and np.all(inp.z > 0)), name,
                    f"the controller's input is not finite with positive depths: {inp.X}, {inp.Y}, {inp.z}")
            stamps.append(obs.t)
            d.write(Command(0.2, 0.05, -0.02))
            if d.simulated:
                d.advance(sc.Ts)
        _expect(bool(np.all(np.diff(stamps) > 0)), name, f"time stamps not increasing: {stamps}")
        if d.simulated:
            _expect(bool(np.allclose(np.diff(stamps), sc.Ts)), name, f"a simulator's stamps not Ts apart: {stamps}")


def close_is_idempotent_and_final(make, sc) -> None:
    """close() twice, before configure or after a run, is no error; after it, I/O is."""
    d = make(sc)
    d.close()
    d.close()
    d2 = make(sc)
    with d2:
        d2.read()
    _expect(d2.state == "finalized", "close_is_idempotent_and_final", f"state {d2.state!r} after the with block")
    d2.close()
    _raises("close_is_idempotent_and_final", "read() after close", d2.read)


def deactivate_then_reactivate(make, sc) -> None:
    """deactivate() leaves it inactive (no write), activate() again runs."""
    d = make(sc)
    try:
        d.configure()
        d.activate()
        d.write(Command(0.3, 0.0, 0.0))
        d.deactivate()
        _expect(d.state == "inactive", "deactivate_then_reactivate", f"state {d.state!r} after deactivate()")
        _raises("deactivate_then_reactivate", "write() after deactivate", d.write, Command.zero())
        d.activate()
        d.read()
    finally:
        d.close()


def commands_move_the_robot_as_eq1(make, sc) -> None:
    """Driving straight at v for n periods advances the odometry's l by n·v·Ts: to 2 %
    on a simulator, 15 % on the wall clock (the motors' lag and the schedule's lead)."""
    with make(sc) as d:
        l0 = d.read().l
        for _ in range(10):
            d.write(Command(0.2, 0.0, 0.0))
            _period(d, sc.Ts)
        moved, want = d.read().l - l0, 10 * 0.2 * sc.Ts
        tol = 0.02 if d.simulated else 0.15
        _expect(abs(moved - want) <= tol * want, "commands_move_the_robot_as_eq1",
                f"l advanced {moved:.4f} m, eq. 1 gives {want:.4f} m (±{tol:.0%})")


def odometry_heading_follows_omega(make, sc) -> None:
    """Turning on the spot at ω for n periods turns the odometry heading by n·ω·Ts."""
    name = "odometry_heading_follows_omega"
    with make(sc) as d:
        h0 = d.read().heading
        _expect(h0 is not None and abs(h0) < 1e-3, name, f"heading {h0} at activation, not 0")
        for _ in range(10):
            d.write(Command(0.0, 0.4, 0.0))
            _period(d, sc.Ts)
        turned, want = d.read().heading - h0, 10 * 0.4 * sc.Ts
        tol = 0.02 if d.simulated else 0.15
        _expect(abs(turned - want) <= tol * want, name, f"turned {turned:.4f} rad, eq. 1 gives {want:.4f} rad")


def ground_truth_matches_the_start_pose(make, sc) -> None:
    """A simulator's ground truth at activation is the scenario's start, free of
    collision and occlusion; a backend without truth returns None."""
    name = "ground_truth_matches_the_start_pose"
    with make(sc) as d:
        gt = d.ground_truth()
        if gt is None:
            _expect(not d.simulated, name, "a simulator gives no ground truth")
            return
        st = sc.start_state()
        got, want = (gt.x, gt.y, gt.theta, gt.theta_pl), (st.x, st.y, st.theta, st.theta_pl)
        _expect(bool(np.allclose(got, want, atol=1e-3, rtol=0)), name, f"(x, y, θ, θ_pl) {got}, start {want}")
        _expect(not gt.collision and gt.occluded == 0 and gt.out_of_view == 0, name,
                "a collision, an occlusion or a point out of view at the start")


def _points(make, sc, perception, n: int = 20) -> np.ndarray:
    out = []
    with make(sc) as d:
        perceive = perception(sc, d)
        for k in range(n):
            obs = d.read()
            seen, _ = perceive(obs)
            out.append(np.concatenate([[obs.t, obs.phi, obs.l], seen.features.points_px.ravel()]))
            d.write(Command(0.2, 0.1 * math.sin(k), 0.05))
            if d.simulated:
                d.advance(sc.Ts)
    return np.array(out)


def same_seed_same_run(make, noisy, perception) -> None:
    """With pixel noise (``noisy``): the same seed gives the same run, another seed
    another draw. A simulator bit for bit; a wall-clock backend within 0.05 px (timing
    moves the robot by micrometres), its seeded 0.5 px noise a new draw with a new seed
    (more than 0.3 px apart); physical sensors (``seeded = False``) the same detections
    whatever the seed."""
    name = "same_seed_same_run"
    a, b = _points(make, noisy, perception), _points(make, noisy, perception)
    c = _points(make, replace(noisy, seed=noisy.seed + 1), perception)
    probe = make(noisy)
    simulated, seeded = probe.simulated, getattr(probe, "seeded", True)
    probe.close()
    px = slice(3, None)
    if simulated:
        _expect(bool(np.array_equal(a, b)), name, "two runs of one seed differ")
        _expect(not np.array_equal(a, c), name, "another seed gives the same run: the noise is not the seed's")
        return
    _expect(float(np.max(np.abs(a[:, px] - b[:, px]))) < 0.05, name, "two runs of one seed differ by 0.05 px")
    apart = float(np.max(np.abs(a[:, px] - c[:, px])))
    if seeded:
        _expect(apart > 0.3, name, f"another seed's noise is within {apart:.3f} px of the first's")
    else:
        _expect(apart < 0.05, name, f"physical sensors moved by {apart:.3f} px with the seed")


CHECKS = (io_only_when_active, reads_are_finite_and_time_stamped, close_is_idempotent_and_final,
          deactivate_then_reactivate, same_seed_same_run, commands_move_the_robot_as_eq1,
          ground_truth_matches_the_start_pose, odometry_heading_follows_omega)


def default_scenarios():
    """(nominal, noisy): the shipped nominal mission, and the same with 0.5 px of pixel
    noise (geometric sensors, seed 7)."""
    from harness.scenario import SCENARIO_DIR, SensorsCfg, load_scenario
    nominal = load_scenario(SCENARIO_DIR / "nominal.yaml")
    return nominal, replace(nominal, sensors=SensorsCfg(mode="geometric", pixel_noise_px=0.5), seed=7)


def run_check(check, make: Callable, nominal, noisy, perception=None) -> None:
    """One of ``CHECKS`` on the backend ``make`` builds."""
    if perception is None:
        from harness.perception import Perception
        perception = Perception.for_run
    if check is same_seed_same_run:
        check(make, noisy, perception)
    elif check is reads_are_finite_and_time_stamped:
        check(make, nominal, perception)
    else:
        check(make, nominal)


def check_driver(make: Callable, nominal=None, noisy=None, checks=CHECKS) -> None:
    """Every check in ``checks`` against the backend ``make(scenario)`` builds, on the
    shipped nominal mission unless scenarios are given; the first rule broken raises
    ``ConformanceError``."""
    if nominal is None or noisy is None:
        nominal, noisy = default_scenarios()
    for check in checks:
        run_check(check, make, nominal, noisy)
