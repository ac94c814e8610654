"""The controller's side of the CAN feedback and the command schedule, on python-can's
in-process ``virtual`` bus: each feedback frame's own freshness (a stale wheel-position
or pan-angle frame fails the run, however many wheel-speed frames still arrive), the
motor node's E2E rule applied to the feedback, the 24-bit wheel position's wrap, the
sender's re-phase race and its error state, and the motor limits' single source.

Over 500 lines on purpose: one fixture (the bus pair with a scripted board) serves
every rule of the listener and the schedule."""

from __future__ import annotations

import itertools
import threading
import time

import can
import pytest

from drivers.can.codec import (PAN_COMMAND, PAN_FEEDBACK, WHEEL_COMMAND, WHEEL_POSITION, WHEEL_SPEED, Codec,
                               body_velocity)
from drivers.errors import DriverTimeoutError
from harness.scenario import SCENARIO_DIR, load_scenario

_channels = itertools.count()
NAMES = {WHEEL_SPEED: "WheelSpeedFeedback", PAN_FEEDBACK: "PanFeedback", WHEEL_POSITION: "WheelPositionFeedback"}


@pytest.fixture(scope="module")
def codec():
    return Codec()


@pytest.fixture(scope="module")
def sc():
    return load_scenario(SCENARIO_DIR / "nominal.yaml")


class Board:
    """The motor controllers' side, by hand: feedback frames with chosen counters,
    values and CRCs, on a second handle of the link's bus."""

    def __init__(self, channel: str, codec: Codec):
        # its frames keep the timestamps they are given (default: the wall clock when sent)
        self.bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
        self.stamp_offset = 0.0                   # s added to the wall clock: a stepped stamping clock
        self.codec = codec
        self.counter = {WHEEL_SPEED: 0, PAN_FEEDBACK: 0, WHEEL_POSITION: 0}
        self.pos = [0.0, 0.0]
        self.pan = 0.0
        self.sent = 0

    def frame(self, fid: int, counter: int | None = None, corrupt: bool = False, **sig) -> None:
        """One frame of ``fid``: its counter (default: the next one), its signals
        (default: the board's state); ``corrupt``: a flipped bit, CRC no longer valid."""
        if counter is None:
            counter = self.counter[fid]
            self.counter[fid] = (counter + 1) % 16
        if not sig:
            sig = {WHEEL_SPEED: {"LeftWheelSpeed": 0.5, "RightWheelSpeed": 0.5, "Mode": 1},
                   PAN_FEEDBACK: {"PanAngle": self.pan, "Mode": 1},
                   WHEEL_POSITION: {"LeftWheelPosition": self.pos[0], "RightWheelPosition": self.pos[1]}}[fid]
        data = bytearray(self.codec.encode(fid, sig, counter))
        if corrupt:
            data[0] ^= 0x04
        self.bus.send(can.Message(arbitration_id=fid, data=bytes(data), is_extended_id=False,
                                  timestamp=time.time() + self.stamp_offset))
        self.sent += 1

    def period(self, ids=(WHEEL_SPEED, PAN_FEEDBACK, WHEEL_POSITION), **kw) -> None:
        for fid in ids:
            self.frame(fid, **kw)

    def shutdown(self) -> None:
        self.bus.shutdown()


def _settle(link, board, timeout: float = 2.0) -> None:
    """Until the link's receiving thread has handled every frame the board sent."""
    deadline = time.monotonic() + timeout
    while link.feedback.received < board.sent:
        assert time.monotonic() < deadline, "the receiving thread did not reach the board's frames"
        time.sleep(0.002)


@pytest.fixture
def bus_pair(codec, sc):
    """An opened CanLink and a Board on a fresh in-process channel; both closed after."""
    made = []

    def make(**link_kw):
        from drivers.can.link import CanLink

        ch = f"feedback-{next(_channels)}"
        link = CanLink("hil", sc, channel=ch, interface="virtual", **link_kw)
        link.open()
        board = Board(ch, codec)
        made.append((link, board))
        return link, board

    yield make
    for link, board in made:
        link.close()
        board.shutdown()


def _started(make, periods: int = 5, dt: float = 0.01, **link_kw):
    """A link started on the board's first feedback periods (every ``dt``)."""
    link, board = make(**link_kw)
    for _ in range(periods):
        board.period()
        time.sleep(dt)
    _settle(link, board)
    link.start(wait_s=1.0)
    return link, board


# -- freshness per frame -------------------------------------------------------------------
@pytest.mark.parametrize("stale", [WHEEL_POSITION, PAN_FEEDBACK], ids=["wheel-position", "pan-angle"])
def test_a_stale_frame_fails_while_wheel_speeds_keep_arriving(bus_pair, stale):
    """The wheel-position (odometry) or pan-angle (φ) frame stops; the wheel speeds and
    the other frame go on every 10 ms. Before, one time stamp refreshed by any of the
    three frames kept the frozen value "fresh" for ever."""
    link, board = _started(bus_pair, feedback_timeout_s=0.2)
    link.positions()
    others = [fid for fid in (WHEEL_SPEED, PAN_FEEDBACK, WHEEL_POSITION) if fid != stale]
    t = time.monotonic()
    while time.monotonic() - t < 0.4:
        board.period(others)
        time.sleep(0.01)
    _settle(link, board)
    with pytest.raises(DriverTimeoutError) as err:
        link.positions()
    msg = str(err.value)
    assert NAMES[stale] in msg and f"0x{stale:03X}" in msg and "s old" in msg and "limit 0.20 s" in msg, msg
    age = float(msg.split(" is ")[1].split(" s old")[0])
    assert 0.35 <= age < 1.0, msg
    assert "\n" not in msg
    for fid in others:                            # the frames still arriving are not what is blamed
        assert f"{NAMES[fid]} (0x" not in msg


@pytest.mark.slow
def test_a_stale_position_frame_ends_the_run_with_exit_3(tmp_path, capsys, monkeypatch):
    """The whole route: the motor node (in a thread) stops sending its wheel positions
    2 s in; the run ends with exit 3 and one line naming the frame and its age."""
    from drivers.can.motor_node import MotorNode
    from harness.cli import main

    real = MotorNode.feedback

    def feedback(self):
        out = real(self)
        if self.stats.feedback_frames > 3 * 200:  # 200 periods of 10 ms, three frames each
            out = [m for m in out if m.arbitration_id != WHEEL_POSITION]
        return out

    monkeypatch.setattr(MotorNode, "feedback", feedback)
    out = tmp_path / "run"
    rc = main(["run", "nominal", "--driver", "hil", "--world", "kinematic", "--interface", "virtual",
               "--channel", "stale-position", "--motor-node-thread", "--out", str(out), "--quiet", "--no-plots"])
    err = capsys.readouterr().err
    assert rc == 3, err
    lines = [ln for ln in err.splitlines() if ln.startswith("harness: driver error:")]
    assert len(lines) == 1 and "WheelPositionFeedback (0x212) is" in lines[0] and "s old" in lines[0], err
    assert "Traceback" not in err


@pytest.mark.slow
def test_feedback_a_receiving_thread_runs_behind_is_old(bus_pair, monkeypatch):
    """Frames handled 1.5 s after they were on the bus (the receiving thread starved
    behind a backlog) are 1.5 s old, not fresh: their age is the bus time's, on the
    monotonic clock, not the moment the thread got to them."""
    from drivers.can.feedback import FeedbackListener

    real = FeedbackListener.on_message_received

    def slow(self, msg):
        if msg.arbitration_id == 0x300:           # another board's traffic, slow to handle
            time.sleep(0.005)
        real(self, msg)

    link, board = _started(bus_pair, feedback_timeout_s=0.3)
    monkeypatch.setattr(FeedbackListener, "on_message_received", slow)
    for k in range(300):                          # 1.5 s of backlog for the receiving thread
        board.bus.send(can.Message(arbitration_id=0x300, data=k.to_bytes(8, "little"), is_extended_id=False,
                                   timestamp=time.time()))
        board.sent += 1
    board.period()                                # new frames, queued behind the backlog
    _settle(link, board, timeout=5.0)
    with pytest.raises(DriverTimeoutError, match=r"WheelPositionFeedback \(0x212\) is 1\.\d+ s old") as err:
        link.positions()
    assert "behind the bus" in str(err.value)
    assert link.report()["rx_lag_max_ms"] > 1200


def test_a_step_of_the_stamping_clock_neither_ages_nor_freshens_feedback(bus_pair):
    """The frames' timestamps jump 10 min back, then an hour ahead (the wall clock
    stepped by NTP at boot): the feedback stays fresh and no lag is reported. Before,
    the wall-clock difference reported the receiving thread 600 s behind the bus."""
    link, board = _started(bus_pair, feedback_timeout_s=0.2)
    for offset in (-600.0, 3600.0):
        board.stamp_offset = offset
        for _ in range(10):
            board.period()
            time.sleep(0.01)
        _settle(link, board)
        link.positions()
        assert link.feedback.behind() < 0.1
    rep = link.report()
    assert rep["rx_lag_max_ms"] < 100 and rep["stamp_clock_steps"] == 2, rep
    board.stamp_offset = 3600.0                   # and a frame that stops is still found stale
    t = time.monotonic()
    while time.monotonic() - t < 0.3:
        board.period((WHEEL_SPEED, WHEEL_POSITION))
        time.sleep(0.01)
    _settle(link, board)
    with pytest.raises(DriverTimeoutError, match=r"PanFeedback \(0x211\) is 0\.\d+ s old"):
        link.positions()


# -- E2E on the feedback --------------------------------------------------------------------
def test_feedback_counter_repeat_and_jump_are_counted_and_not_applied(bus_pair):
    """The motor node's rule on the feedback: +1 applied, +2 applied (one frame lost,
    counted), a repeat and a jump (3..15) counted and not applied; after a jump the
    next frame 1 or 2 past the last applied one is."""
    link, board = bus_pair(feedback_period_s=0.1)     # re-synchronised only after 0.3 s without one
    f = link.feedback

    def pos(counter, value):
        board.frame(WHEEL_POSITION, counter=counter, LeftWheelPosition=value, RightWheelPosition=-value)
        _settle(link, board)
        return f.positions()[0]

    assert pos(0, 1.0) == pytest.approx(1.0)
    assert pos(1, 1.1) == pytest.approx(1.1)
    assert pos(1, 5.0) == pytest.approx(1.1)               # repeat: not applied
    assert f.repeats == 1 and f.counter_gaps == 1
    assert pos(3, 1.3) == pytest.approx(1.3)               # +2: one frame lost, applied
    assert f.counter_gaps == 2
    assert pos(9, 7.0) == pytest.approx(1.3)               # jump of 6: not applied
    assert f.jumps == 1 and f.counter_gaps == 3
    assert pos(10, 8.0) == pytest.approx(1.3)              # the jumped-to counter is not adopted
    assert pos(4, 1.4) == pytest.approx(1.4)               # +1 past the last applied
    assert f.frame(WHEEL_POSITION)[0]["AliveCounter"] == 4
    rep = link.report()
    assert rep["feedback_repeats"] == 1 and rep["feedback_jumps"] == 2 and rep["feedback_counter_gaps"] == 4
    assert rep["feedback_frames"] == 4


def test_a_repeated_pan_frame_is_not_applied(bus_pair):
    link, board = bus_pair(feedback_period_s=0.1)
    board.frame(PAN_FEEDBACK, counter=7, PanAngle=0.25)
    board.frame(PAN_FEEDBACK, counter=7, PanAngle=0.75)
    _settle(link, board)
    assert link.feedback.positions()[2] == pytest.approx(0.25) and link.feedback.repeats == 1


def test_a_crc_bad_position_frame_is_not_applied_and_the_position_goes_stale(bus_pair):
    """Every wheel-position frame with a bad CRC while the other frames are good:
    none applied (counted as bad), and the positions become stale and fail, though
    frames keep arriving."""
    link, board = _started(bus_pair, feedback_timeout_s=0.2)
    p0 = link.positions()
    board.pos = [3.0, 3.0]
    t = time.monotonic()
    while time.monotonic() - t < 0.35:
        board.period((WHEEL_SPEED, PAN_FEEDBACK))
        board.frame(WHEEL_POSITION, corrupt=True)
        time.sleep(0.01)
    _settle(link, board)
    assert link.feedback.bad >= 20 and link.feedback.positions()[:2] == p0[:2]
    with pytest.raises(DriverTimeoutError, match=r"WheelPositionFeedback \(0x212\) is"):
        link.positions()
    assert link.report()["feedback_bad"] == link.feedback.bad


def test_the_24_bit_wheel_position_wraps_into_continuous_odometry(bus_pair, sc):
    """A controller's 24-bit position counter wrapping past +8388.607 rad to
    −8388.608 rad (and back, reversing): l goes on smoothly."""
    link, board = bus_pair()
    span = 2 ** 24 * 0.001                                  # rad: the counter's range
    raw = [8387.9 + 0.1 * k for k in range(12)]             # through +8388.607
    wrapped = [v - span if v > 8388.607 else v for v in raw]
    assert any(v < 0 for v in wrapped)
    r, s = sc.robot.wheel_radius, sc.robot.wheel_separation
    ls = []
    for k, v in enumerate(wrapped + wrapped[-2::-1]):       # forward through the wrap, then back
        board.frame(WHEEL_POSITION, counter=k % 16, LeftWheelPosition=round(v, 3),
                    RightWheelPosition=round(v, 3))
        _settle(link, board)
        left, right, _ = link.feedback.positions()
        if k == 0:
            p0 = (left, right)
        ls.append(body_velocity(left - p0[0], right - p0[1], r, s)[0])
    steps = [b - a for a, b in zip(ls, ls[1:])]
    assert all(abs(abs(d) - 0.1 * r) < 1e-6 for d in steps), steps   # 0.1 rad a frame, each way
    assert max(ls) == pytest.approx(1.1 * r, abs=1e-6) and ls[-1] == pytest.approx(0.0, abs=1e-6)


# -- the node's own state: its watchdog and the command frames it refused -----------------------
def test_the_nodes_watchdog_trips_and_refused_frames_are_counted_and_reported(bus_pair):
    """The node's Status bit 0 rising twice is two trips; its wrapping 8-bit count of
    refused command frames, 0 in the start-up frames, then 250, …, 255, 1, …, 4
    across the wrap, is 260 refused. Both reach the warnings and the final line's
    bus part."""
    from drivers.can.hil import HilDriver
    from harness.summary import final_brief

    link, board = _started(bus_pair)
    # (status, refused count) per period: the count from 250 across the 8-bit wrap
    for status, rej in ((0, 250), (0, 250), (1, 253), (1, 255), (0, 255), (0, 1), (1, 2), (1, 4)):
        for fid, sig in ((WHEEL_SPEED, {"LeftWheelSpeed": 0.5, "RightWheelSpeed": 0.5, "Mode": 1}),
                         (PAN_FEEDBACK, {"PanAngle": 0.0, "Mode": 1})):
            board.frame(fid, Status=status, RejectedFrames=rej, **sig)
        board.frame(WHEEL_POSITION)
        time.sleep(0.005)
    _settle(link, board)
    rep = link.report()
    assert rep["watchdog_seen"] and rep["watchdog_trips"] == 2
    assert rep["node_rejected_frames"] == 250 + 10, rep
    summary = {"steps": 10, "Ts": 0.15, "can": rep}
    warnings = [w for _, w in HilDriver.findings(summary, 0.15)]
    assert any("tripped 2 times" in w for w in warnings), warnings
    assert any("refused 260 frames" in w for w in warnings), warnings
    brief = final_brief(summary, HilDriver)
    assert "watchdog tripped 2x" in brief and "260 frames refused" in brief
    assert final_brief({"steps": 10, "Ts": 0.15, "can": {}}, HilDriver) == ""


def test_a_node_still_stopped_by_its_watchdog_at_the_start_is_no_trip_of_this_run(bus_pair):
    """The node's watchdog stays tripped after the last run's stop frames until
    commands come back, and its refusal count holds the last run's refusals: this
    run's first frames are the baseline, not a trip and not refusals."""
    link, board = bus_pair()
    for status in (1, 1, 1, 0, 0, 0):          # tripped at the start, cleared by our commands
        for fid, sig in ((WHEEL_SPEED, {"LeftWheelSpeed": 0.0, "RightWheelSpeed": 0.0, "Mode": 0}),
                         (PAN_FEEDBACK, {"PanAngle": 0.0, "Mode": 0})):
            board.frame(fid, Status=status, RejectedFrames=17, **sig)
        board.frame(WHEEL_POSITION)
        time.sleep(0.01)
    _settle(link, board)
    rep = link.report()
    assert rep["watchdog_trips"] == 0 and not rep["watchdog_seen"] and rep["node_rejected_frames"] == 0, rep


# -- where the counters come from -------------------------------------------------------------
@pytest.mark.slow
def test_a_quiet_bus_is_not_taken_for_a_receiving_thread_behind_it(bus_pair):
    """No feedback on the bus at all (a controller at 20 Hz or slower leaves 50 ms and
    more between frames): the receiving thread is current, the echo of our own frames
    decides the counters every period. Before, the wall-clock age of the latest frame
    (> 50 ms on such a bus) made every period fall back on the schedule's guess."""
    from drivers.base import Command
    from drivers.can.sender import PeriodicSender

    link, _board = bus_pair()
    link.sender = PeriodicSender(link.bus, link.Ts, (WHEEL_COMMAND, PAN_COMMAND), use_bcm=False, lead_s=0.03)
    t = time.monotonic()
    for k in range(8):
        link.command(Command(0.01 * (k + 1), 0.0, 0.0))
        t += link.Ts
        time.sleep(max(0.0, t - time.monotonic()))
    link.sender.stop()
    assert link.stale_echo_updates == 0
    assert link.feedback.tx_counter[WHEEL_COMMAND] == 7


# -- the sender ------------------------------------------------------------------------------------
class FakeClock:
    def __init__(self, t: float = 100.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


def _payload(codec, k: int) -> dict:
    return {WHEEL_COMMAND: codec.encode(WHEEL_COMMAND, {"LeftWheelVelocity": 0.01 * k, "Mode": 1}, k),
            PAN_COMMAND: codec.encode(PAN_COMMAND, {"PanVelocity": 0.01 * k, "Mode": 1}, k)}


def _hold_task_creation(monkeypatch):
    """(release, held): the broadcast-manager tasks' creating thread signals ``held``
    and waits for ``release`` before it creates them."""
    from drivers.can.sender import PeriodicSender

    release, held = threading.Event(), threading.Event()
    real = PeriodicSender._start_bcm

    def slow_start(self, gen):
        held.set()
        assert release.wait(5.0)
        real(self, gen)

    monkeypatch.setattr(PeriodicSender, "_start_bcm", slow_start)
    return release, held


def test_updates_while_the_tasks_are_recreated_are_kept(codec, monkeypatch):
    """A re-phase stops the broadcast-manager tasks and creates new ones in a thread;
    here that creation is held until two more updates have come (each for the next
    transmission, not late). Before, each raised KeyError inside update() and the run
    ended with exit 3; now no error, and the tasks start with the latest payload."""
    from drivers.can.sender import PeriodicSender

    ch = f"rephase-{next(_channels)}"
    bus = can.Bus(interface="virtual", channel=ch)
    monitor = can.Bus(interface="virtual", channel=ch)
    clock = FakeClock()
    release, held = _hold_task_creation(monkeypatch)
    s = PeriodicSender(bus, 0.15, (WHEEL_COMMAND, PAN_COMMAND), use_bcm=True, lead_s=0.03, clock=clock)
    try:
        for k in range(3):                      # two warm-up updates, then the first phase
            s.update(_payload(codec, k))
            clock.t += 0.15
        assert held.wait(2.0) and s.t0 is not None and not s.tasks
        clock.t = s.t0 + 0.05                   # 100 ms before the next transmission: in time
        s.update(_payload(codec, 3))
        clock.t += 0.02
        s.update(_payload(codec, 4))
        assert s.errors == 0 and s.error is None and s.rephased == 0
        release.set()
        deadline = time.monotonic() + 2.0
        while not s.tasks and time.monotonic() < deadline:
            time.sleep(0.005)
        time.sleep(0.05)
    finally:
        release.set()
        s.stop()
    frames = []
    while (m := monitor.recv(timeout=0.0)) is not None:
        frames.append(m)
    monitor.shutdown()
    bus.shutdown()
    assert s.errors == 0 and s.take_error() is None and s.updates == 5
    latest = _payload(codec, 4)
    for fid in (WHEEL_COMMAND, PAN_COMMAND):
        sent = [bytes(m.data) for m in frames if m.arbitration_id == fid]
        assert sent[:2] == [_payload(codec, 0)[fid], _payload(codec, 1)[fid]]       # the warm-up
        assert len(sent) >= 3 and set(sent[2:]) == {latest[fid]}                   # the tasks: the latest only


class KernelTask:
    """A broadcast-manager task as the kernel runs it (net/can/bcm.c): the frame goes
    out as the task starts (STARTTIMER implies TX_ANNOUNCE), then one period after each
    transmission, from when it actually fired; ``modify_data`` only replaces the data."""

    def __init__(self, clock, data, period):
        self.clock, self.period = clock, period
        self.sent = [(clock(), data)]
        self.data = data

    def modify_data(self, msg):
        self.data = bytes(msg.data)

    def fire(self, late: float = 0.0) -> float:
        """The next transmission, ``late`` after its due time; returns that time."""
        t = self.sent[-1][0] + self.period + late
        self.sent.append((t, self.data))
        return t

    def stop(self):
        pass


def test_without_an_echo_the_schedule_never_claims_a_frame_the_kernel_did_not_send(codec, monkeypatch):
    """What ``latest_sent`` says against what a kernel task sent. Claiming a payload went
    out that did not hands its counter on with none of its frames on the bus: the next
    frame steps by 2 (the CI run in the VM showed one). Three ways that happened: the
    tasks created late (the creating thread woke 0.5 s after its phase), the phase taken
    from the request rather than the start, and a kernel timer firing late, which moves
    every later transmission."""
    from drivers.can.sender import PeriodicSender

    clock = FakeClock()
    release, held = _hold_task_creation(monkeypatch)

    class Bus:
        def __init__(self):
            self.tasks = []

        def send(self, msg, timeout=None):
            pass

        def send_periodic(self, msg, period):
            self.tasks.append(KernelTask(clock, bytes(msg.data), period))
            return self.tasks[-1]

    def out(k):                                 # the wheel task sent payload k
        return any(d == _payload(codec, k)[WHEEL_COMMAND] for _, d in bus.tasks[0].sent)

    bus = Bus()
    P = 0.15
    s = PeriodicSender(bus, P, (WHEEL_COMMAND, PAN_COMMAND), use_bcm=True, lead_s=0.03, clock=clock)
    try:
        for k in range(3):                      # two warm-up updates, then the phase is asked for
            s.update(_payload(codec, k))
            clock.t += P
        assert held.wait(2.0)
        clock.t = s.t0 + 0.5                    # the creating thread has not run: nothing sent
        assert not bus.tasks and s.latest_sent() is False
        release.set()
        deadline = time.monotonic() + 2.0
        while not s.tasks and time.monotonic() < deadline:
            time.sleep(0.005)
        start = bus.tasks[0].sent[0][0]
        assert out(2) and s.latest_sent() is True         # sent as the task started
        clock.t = start + 0.10                  # in time for the next transmission (modify_data)
        s.update(_payload(codec, 3))
        assert s.rephased == 0
        clock.t = start + 0.13
        assert not out(3) and s.latest_sent() is False
        fired = bus.tasks[0].fire(late=0.08)    # 80 ms late: every later one is due 150 ms after it
        clock.t = fired + 0.02
        assert out(3) and s.latest_sent(seen=fired) is True
        clock.t = fired + 0.03                  # in time for the requested phase's next (start + 0.30)
        s.update(_payload(codec, 4))
        assert s.rephased == 0
        clock.t = start + 0.33                  # past that one; the kernel's is at start + 0.38
        assert not out(4) and s.latest_sent(seen=fired) is False      # the echo's anchor knows
        fired = bus.tasks[0].fire(late=0.0)
        clock.t = fired + 0.02
        assert out(4) and s.latest_sent(seen=fired) is True
    finally:
        release.set()
        s.stop()
    assert s.errors == 0


def test_a_failed_modify_data_while_the_tasks_start_is_recorded(codec, monkeypatch):
    """An update that lands while the tasks are being created is handed on to them by
    the creating thread; a failure there is recorded, not the thread's silent end."""
    from drivers.can.sender import PeriodicSender

    class BadTask:
        def modify_data(self, msg):
            raise can.CanOperationError("modify_data failed")

        def stop(self):
            pass

    died = []
    monkeypatch.setattr(threading, "excepthook", lambda args: died.append(args.exc_value))
    ch = f"modify-{next(_channels)}"
    bus = can.Bus(interface="virtual", channel=ch)
    clock = FakeClock()
    s = PeriodicSender(bus, 0.15, (WHEEL_COMMAND, PAN_COMMAND), use_bcm=True, lead_s=0.03, clock=clock)
    late = _payload(codec, 3)
    updater = []

    def send_periodic(msg, period):
        if not updater:                         # an update comes while the tasks are created
            clock.t = s.t0 + 0.05
            th = threading.Thread(target=s.update, args=(late,))
            updater.append(th)
            th.start()
            deadline = time.monotonic() + 2.0
            while s.payload != late and time.monotonic() < deadline:
                time.sleep(0.001)
        return BadTask()

    monkeypatch.setattr(bus, "send_periodic", send_periodic)
    try:
        for k in range(3):
            s.update(_payload(codec, k))
            clock.t += 0.15
        deadline = time.monotonic() + 2.0
        while (not updater or updater[0].is_alive() or s.errors < 2) and time.monotonic() < deadline:
            time.sleep(0.005)
        time.sleep(0.05)
    finally:
        s.stop()
        bus.shutdown()
    assert not died, died
    assert s.errors == 4                        # both identifiers: the creating thread's and the update's
    assert "modify_data failed" in str(s.take_error())


def test_an_error_recorded_by_another_thread_survives_the_tx_thread(codec, monkeypatch):
    """The deadline thread's successful periods used to set ``error = None``: a failure
    the loop's thread recorded (a warm-up send) was gone before the loop looked."""
    from can.interfaces.virtual import VirtualBus

    from drivers.can.sender import PeriodicSender

    ch = f"errors-{next(_channels)}"
    bus = can.Bus(interface="virtual", channel=ch)
    real_send, calls = VirtualBus.send, {"n": 0}

    def send(self, msg, timeout=None):
        calls["n"] += 1
        if calls["n"] == 3:                     # the second warm-up update's first frame
            raise can.CanOperationError("Failed to transmit: [Errno 105] No buffer space available")
        return real_send(self, msg, timeout)

    monkeypatch.setattr(VirtualBus, "send", send)
    s = PeriodicSender(bus, 0.05, (WHEEL_COMMAND, PAN_COMMAND), use_bcm=False, lead_s=0.01)
    try:
        s.update(_payload(codec, 0))
        s.update(_payload(codec, 1))
        assert s.errors == 1
        s.update(_payload(codec, 2))            # the deadline thread starts
        time.sleep(0.2)                         # several of its periods, each sent
        assert s.sent_periods >= 3
    finally:
        s.stop()
        bus.shutdown()
    assert s.error is not None and "No buffer space" in str(s.error) and s.errors == 1
    err = s.take_error()
    assert err is not None and "No buffer space" in str(err)
    assert s.take_error() is None               # taken once


# -- one source for the motor limits --------------------------------------------------------------------
def test_motor_limits_come_from_the_urdf(tmp_path, monkeypatch, sc):
    """The motor node's defaults, check-frames' and a URDF-less scenario's link all read
    the shipped URDF's joint limits (here a copy with other limits)."""
    from dataclasses import replace

    import drivers.can.motor_node as mn
    from drivers.can.codec import MotorLimits
    from drivers.can.link import motor_limits
    from harness.canlog import check_frames
    from harness.urdf import load_robot_description

    d = load_robot_description(mn.SHIPPED_URDF)
    assert mn.MotorNodeCfg().wheel_speed_max == d.wheel_limits.velocity
    assert mn.MotorNodeCfg().pan_speed_max == d.pan_limits.velocity
    text = mn.SHIPPED_URDF.read_text()
    assert text.count('velocity="12.0"') == 2 and text.count('velocity="3.0"') == 1
    other = tmp_path / "urdf" / "scout.urdf"
    other.parent.mkdir()
    other.write_text(text.replace('velocity="12.0"', 'velocity="10.0"').replace('velocity="3.0"', 'velocity="2.5"'))
    monkeypatch.setattr(mn, "SHIPPED_URDF", other)
    assert (mn.MotorNodeCfg().wheel_speed_max, mn.MotorNodeCfg().pan_speed_max) == (10.0, 2.5)
    bare = replace(sc, robot=replace(sc.robot, urdf=None))
    assert motor_limits(bare) == MotorLimits(10.0, 2.5)
    assert motor_limits(sc) == MotorLimits(d.wheel_limits.velocity, d.pan_limits.velocity)
    # a command at 11 rad/s: inside the shipped 12, beyond this URDF's 10
    codec = Codec()
    log = tmp_path / "can.log"
    lines = []
    for k in range(3):
        w = codec.encode(WHEEL_COMMAND, {"LeftWheelVelocity": 11.0, "RightWheelVelocity": 11.0, "Mode": 1}, k)
        p = codec.encode(PAN_COMMAND, {"PanVelocity": 0.0, "Mode": 1}, k)
        lines += [f"({1000 + 0.15 * k:.6f}) vcan0 110#{w.hex().upper()}",
                  f"({1000 + 0.15 * k + 1e-4:.6f}) vcan0 111#{p.hex().upper()}"]
    log.write_text("\n".join(lines) + "\n")
    rep = check_frames(log)
    assert rep["commands"]["WheelCommand"]["range"] == 3
    assert check_frames(log, wheel_max=12.0)["commands"]["WheelCommand"]["range"] == 0


# -- the feedback period: the DBC's, and a timeout that fits it -----------------------------
def test_a_feedback_timeout_shorter_than_three_dbc_periods_is_a_configuration_error(codec, sc):
    """The DBC sends the wheel positions every 10 ms (GenMsgCycleTime): a 20 ms limit
    would stop a healthy bus between two frames. Before, it was widened to three
    measured periods without a word."""
    from drivers.can.link import CanLink
    from drivers.errors import DriverConfigurationError

    assert codec.message(WHEEL_POSITION).cycle_time == 10
    with pytest.raises(DriverConfigurationError, match=r"--feedback-timeout-ms 20 .*3 periods of "
                                                       r"WheelPositionFeedback \(every 10 ms, the DBC's "
                                                       r"GenMsgCycleTime\): use at least 30"):
        CanLink("hil", sc, channel="x", interface="virtual", feedback_timeout_s=0.02)
    with pytest.raises(DriverConfigurationError, match=r"every 100 ms, configured\): use at least 300"):
        CanLink("hil", sc, channel="x", interface="virtual", feedback_timeout_s=0.2, feedback_period_s=0.1)
    CanLink("hil", sc, channel="x", interface="virtual", feedback_timeout_s=0.03)      # 3 periods: accepted
    CanLink("hil", sc, channel="x", interface="virtual", feedback_timeout_s=0.3, feedback_period_s=0.1)


def test_the_stale_limit_is_the_timeout_whatever_the_measured_period(bus_pair):
    """Feedback every 60 ms on a bus whose DBC says 10 ms: the limit stays the 150 ms
    asked for (it was max(timeout, 3 measured periods) = 180 ms), the report gives
    the measured and the DBC's periods, and the run's warnings say they differ."""
    from drivers.can.diagnostics import bus_findings

    link, board = _started(bus_pair, periods=6, dt=0.06, feedback_timeout_s=0.15)
    for fid in (WHEEL_POSITION, PAN_FEEDBACK):
        assert link.feedback.stale_after(fid) == 0.15
        assert link.feedback.expected_period(fid) == 0.01
        assert 0.05 < link.feedback.measured_period(fid) < 0.1
    rep = link.report()
    assert rep["feedback_expected_period_ms"]["WheelPositionFeedback"] == 10.0
    assert rep["feedback_period_ms"]["WheelPositionFeedback"] > 50.0
    warnings = [w for _, w in bus_findings({"steps": 10, "can": rep}, 0.15)]
    assert any(w.startswith("WheelPositionFeedback arrived every") and "not every 10 ms as expected" in w
               for w in warnings), warnings
    healthy = dict(rep, feedback_period_ms={k: 10.2 for k in rep["feedback_period_ms"]})
    assert not any("as expected" in w for _, w in bus_findings({"steps": 10, "can": healthy}, 0.15))
    # the counters' re-synchronisation waits for the slower, measured period
    assert link.feedback.period(WHEEL_POSITION) == link.feedback.measured_period(WHEEL_POSITION)
