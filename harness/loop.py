"""The fixed-period control loop: read → perceive → control → write.

Simulated backends run on simulated time (the loop advances the world by Ts
after each write); real-time backends run on the monotonic clock against
absolute deadlines, and every overrun is counted. Whatever ends the loop
(convergence, the step limit, an exception, Ctrl-C), the robot is left
commanded to zero.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from drivers.base import Command
from drivers.errors import DriverError
from harness.control import Intrinsics
from harness.perception import Perception


@dataclass
class LoopStats:
    steps: int = 0
    deadline_misses: int = 0
    max_overrun_s: float = 0.0
    stopped_by: str = "duration"
    final_zero_sent: bool = False
    errors: list[str] = field(default_factory=list)


def run_loop(driver, controller, perception: Perception | Intrinsics, Ts: float, max_steps: int,
             on_tick: Callable | None = None, should_stop: Callable | None = None,
             clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
             stages=None) -> LoopStats:
    """``perception`` turns each observation into a ``Percept`` and the controller's
    input (an ``Intrinsics`` alone is enough for backends with geometric sensors).
    ``on_tick(obs, seen, inp, out, gt)`` sees each period after the write. ``stages``
    (harness.timing.Stages) accumulates the control time and counts ticks."""
    stats = LoopStats()
    if isinstance(perception, Intrinsics):
        perception = Perception(perception)
    realtime = not driver.simulated
    t_next = clock() + Ts if realtime else 0.0
    perf = time.perf_counter
    try:
        for _ in range(max_steps):
            obs = driver.read()
            seen, inp = perception(obs)
            t0 = perf()
            out = controller.step(inp)
            t1 = perf()
            sent = driver.write(Command(*map(float, out.command)))
            if sent is not None and not np.array_equal(sent.as_array(), out.command):
                out = replace(out, command=sent.as_array())     # the trace records what the frames carry
            stats.steps += 1
            if stages is not None:
                stages.add("control", t1 - t0)
                stages.ticks += 1
            if on_tick is not None:
                on_tick(obs, seen, inp, out, driver.ground_truth())
            reason = should_stop(out) if should_stop is not None else None
            if reason:
                stats.stopped_by = reason if isinstance(reason, str) else "converged"
                break
            if realtime:
                now = clock()
                if now > t_next:
                    stats.deadline_misses += 1
                    stats.max_overrun_s = max(stats.max_overrun_s, now - t_next)
                    t_next = now + Ts    # re-phase instead of bursting to catch up
                else:
                    sleep(t_next - now)
                    t_next += Ts
            else:
                driver.advance(Ts)
    except KeyboardInterrupt:
        stats.stopped_by = "interrupted"
        raise
    except BaseException as exc:
        stats.stopped_by = f"error: {type(exc).__name__}"
        raise
    finally:
        if driver.state == "active":
            try:
                driver.write(Command.zero())
                stats.final_zero_sent = True
            except DriverError as exc:
                stats.errors.append(f"could not command zero: {exc}")
        # the robot was told to stop: the acceleration limiter restarts from rest
        controller.prev_command = controller.prev_command * 0.0
    return stats
