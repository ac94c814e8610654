"""What a run on a CAN bus says about the bus: the backends that own a ``CanLink``
(hil, robot) contribute these findings to the run's summary through
``Driver.findings``, each as the final line's few words and the warning in full."""

from __future__ import annotations


def bus_findings(summary: dict, Ts: float) -> list[tuple[str, str]]:
    """(the final line's words, the warning) for each kind of trouble the summary's
    ``can`` section shows: the receiving thread's worst lag past a period, the node's
    watchdog trips and refused frames, feedback out of sequence; and (warning only)
    frames the bus refused and feedback slower than its expected period."""
    can = summary.get("can") or {}
    out = []
    lag = can.get("rx_lag_max_ms") or 0.0
    if lag > 1e3 * Ts:
        out.append((f"feedback up to {lag / 1e3:.1f} s behind the bus",
                    f"the CAN receiving thread fell {lag / 1e3:.1f} s behind the bus: the controller ran on "
                    "feedback that old"))
    trips = can.get("watchdog_trips") or 0
    if trips:
        out.append((f"watchdog tripped {trips}x", f"the motor node's watchdog tripped {trips} time"
                    f"{'s' * (trips != 1)} (commands arrived too late or were refused)"))
    refused = can.get("node_rejected_frames") or 0
    if refused:
        out.append((f"{refused} frames refused by the node", f"the motor node refused {refused} frames (its E2E "
                    "check of counter, CRC and length, or the mode or range)"))
    lost = {k: can.get(f"feedback_{k}") for k in ("counter_gaps", "repeats", "jumps")}
    if any(lost.values()):
        out.append((f"{lost['counter_gaps'] or 0} feedback counter gaps", "feedback frames out of sequence: "
                    + ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in lost.items() if v)
                    + " (repeats and jumps not applied)"))
    if can.get("tx_errors"):
        out.append(("", f"{can['tx_errors']} command frames the bus refused"))
    expected = can.get("feedback_expected_period_ms") or {}
    for name, ms in (can.get("feedback_period_ms") or {}).items():
        want = expected.get(name)
        if ms is not None and want and ms > 1.5 * want:
            out.append(("", f"{name} arrived every {ms:g} ms, not every {want:g} ms as expected (the DBC's "
                        "GenMsgCycleTime, or the configured period)"))
    return out
