"""Where the SocketCAN tests run: on the host when its kernel has vcan0, else inside
one small VM (virtme-ng, QEMU without KVM, the distribution's kernel) that shares
this filesystem, so the project's .venv works there."""

from __future__ import annotations

import glob
import os
import shutil
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
INSIDE = os.environ.get("HARNESS_SOCKETCAN") == "vm"
ENABLE = ("install the Debian packages qemu-system-x86 linux-image-amd64 kmod busybox-static can-utils and "
          "`pip install virtme-ng` (.ci/run does both), or run on a host whose kernel has vcan with vcan0 up")


def host_has_vcan0() -> bool:
    return has_can_interface("vcan0")


def has_can_interface(name: str) -> bool:
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except (AttributeError, OSError):
        return False
    try:
        s.bind((name,))
        return True
    except OSError:
        return False
    finally:
        s.close()


def vm_tools() -> tuple[list[str] | None, str]:
    """(vng command prefix, '') or (None, why not)."""
    vng = shutil.which("vng") or str(Path(sys.executable).parent / "vng")
    if not Path(vng).exists():
        return None, "virtme-ng (vng) is not installed"
    if not shutil.which("qemu-system-x86_64"):
        return None, "qemu-system-x86_64 is not installed"
    kernels = sorted(glob.glob("/boot/vmlinuz-*"))
    if not kernels:
        return None, "no kernel image in /boot (linux-image-amd64)"
    return [vng, "--disable-kvm", "--run", kernels[-1], "--user", "root", "--memory", "2G"], ""


def run_in_vm(pytest_args: list[str], timeout: float, results: Path, rwdir: Path,
              verbose: bool = False) -> subprocess.CompletedProcess:
    """Boot the VM, bring up vcan0 and run pytest there; the junit report lands in
    ``results`` (shared filesystem), pytest's output in ``results``.out, and
    ``results``.started says that the guest ran the script at all. ``verbose``: the
    guest's kernel and boot console on stdout (quiet otherwise)."""
    prefix, why = vm_tools()
    if prefix is None:
        raise RuntimeError(why)
    py = Path(sys.executable)
    script = results.parent / "guest.sh"
    wd = os.environ.get("HARNESS_TEST_WATCHDOG_MS")
    knob = f"export HARNESS_TEST_WATCHDOG_MS={int(float(wd))}" if wd else ""
    script.write_text(textwrap.dedent(f"""\
        #!/bin/sh
        echo started > {results}.started
        modprobe vcan && modprobe can-raw && modprobe can-bcm
        ip link add dev vcan0 type vcan && ip link set up vcan0 || exit 90
        # a second bus, for the node made late on purpose (the group's node holds vcan0)
        ip link add dev vcan1 type vcan && ip link set up vcan1 || exit 91
        # two more, the fault bench's controller and motor-node buses with its gateway between
        ip link add dev vcan2 type vcan && ip link set up vcan2 || exit 92
        ip link add dev vcan3 type vcan && ip link set up vcan3 || exit 93
        cd {REPO}
        export HARNESS_SOCKETCAN=vm PATH={py.parent}:$PATH PYTHONDONTWRITEBYTECODE=1 HARNESS_FIGURES={rwdir}/figures.json
        {knob}
        {py} -m pytest -q -p no:cacheprovider {' '.join(pytest_args)} --junitxml={results} > {results}.out 2>&1
        echo "exit $?" >> {results}.out
        """))
    script.chmod(0o755)
    env = dict(os.environ, PATH=f"{py.parent}:{os.environ.get('PATH', '')}")
    return subprocess.run(prefix + (["--verbose"] if verbose else []) + ["--rwdir", str(rwdir), "--exec", str(script)],
                          capture_output=True, text=True,
                          timeout=timeout, env=env)
