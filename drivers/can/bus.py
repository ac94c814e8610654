"""Opening a python-can bus by one rule for every command (``harness run`` on a CAN
backend, ``motor-node``, ``sonar-node``, ``replay``): the interface given, else
python-can's own configuration (``~/.canrc``, ``CAN_INTERFACE``), else SocketCAN on
Linux; and the reasons a bus does not open, in words."""

from __future__ import annotations

import errno
import sys

from drivers.errors import DriverConfigurationError


def resolve_interface(interface: str | None, channel: str | None = None) -> str:
    """The python-can interface to use (see the module's rule)."""
    if interface:
        return interface
    import can

    try:
        return can.util.load_config(config={"channel": channel} if channel else None)["interface"]
    except can.CanInterfaceNotImplementedError:
        if sys.platform.startswith("linux"):
            return "socketcan"
        raise DriverConfigurationError("no CAN interface: give --interface (socketcan, virtual, pcan, ...) or "
                                       "configure python-can (~/.canrc or CAN_INTERFACE)") from None


def explain(exc: BaseException, interface: str, channel) -> str:
    """Why opening ``channel`` on ``interface`` failed, in words."""
    code = getattr(exc, "errno", None)
    if code is None and isinstance(exc.__cause__, OSError):
        code = exc.__cause__.errno
    if code == errno.EAFNOSUPPORT:
        return ("this kernel has no SocketCAN (the CAN address family is not supported): load it with "
                "'modprobe can_raw vcan' on a Linux kernel built with CAN, or use --interface virtual")
    if code == errno.ENODEV:
        return (f"no CAN device {channel!r}: create and raise it first (for a virtual bus: "
                f"'ip link add dev {channel} type vcan && ip link set up {channel}')")
    return f"{type(exc).__name__}: {exc}"


def open_bus(channel: str | None, interface: str | None, bitrate: int | None = None, **kw):
    """A python-can bus; DriverConfigurationError with the reason when it does not open."""
    import can

    interface = resolve_interface(interface, channel)
    if channel is None:
        # refused before opening: SocketCAN opens with no channel too, bound to every
        # interface at once, and the run would fail later for another reason
        channel = _configured_channel(can, interface)
        if channel is None:
            raise DriverConfigurationError(
                "no CAN channel given: pass --channel (vcan0, can0, ...) or name one in python-can's "
                "configuration (~/.canrc or CAN_CHANNEL)")
    args = dict(kw, interface=interface, channel=channel)
    if bitrate is not None:
        args["bitrate"] = bitrate
    try:
        return can.Bus(**args)
    except (can.CanError, OSError, ValueError, NotImplementedError, ImportError) as exc:
        raise DriverConfigurationError(f"cannot open CAN channel {channel!r} on {interface}: "
                                       f"{explain(exc, interface, channel)}") from None


def _configured_channel(can, interface: str):
    """The channel python-can's configuration names for ``interface``, or None."""
    try:
        return can.util.load_config(config={"interface": interface}).get("channel")
    except Exception:           # a configuration python-can cannot read names no channel we can use
        return None
