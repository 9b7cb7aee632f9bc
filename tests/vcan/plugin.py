"""pytest plumbing for tests that need a real SocketCAN ``vcan0``.

Tests marked ``@pytest.mark.vcan`` (the marker is declared in pyproject.toml)
and tests asking for the ``vcan_channel`` fixture:

* run directly where the running kernel has ``vcan0`` up, or can create it
  (as root: ``modprobe vcan; ip link add dev vcan0 type vcan; ip link set up
  vcan0``);
* are SKIPPED elsewhere, with the command that runs them in the throw-away
  User-Mode-Linux guest (``tools/vcan-guest``), unless
* ``CAN_HIL_REQUIRE_VCAN=1`` (CI sets it): then a missing ``vcan0`` is an
  error of each such test, with the reason.

This module is loaded by ``tests/vcan/conftest.py`` and registered once as the
plugin ``can_hil_vcan`` (fixtures of a registered plugin are global), so vcan
tests in other folders see ``vcan_channel`` too once it is registered; see
docs/vcan.md for the two lines a root ``tests/conftest.py`` adds to register
it from the start of collection.
"""

from __future__ import annotations

import functools
import os
import re
import shutil
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

PLUGIN_NAME = "can_hil_vcan"
VCAN_CHANNEL = "vcan0"
REQUIRE_ENV = "CAN_HIL_REQUIRE_VCAN"
ARPHRD_CAN = 280
IFF_UP = 0x1
GUEST_HINT = "tools/vcan-guest -- python3 -m pytest -m vcan tests/vcan"


@dataclass(frozen=True)
class VcanState:
    ok: bool
    reason: str = ""
    created: bool = False


def vcan_required() -> bool:
    return os.environ.get(REQUIRE_ENV, "").strip().lower() in {"1", "true", "yes", "on"}


def _sysfs(channel: str) -> Path:
    return Path("/sys/class/net") / channel


def _run(cmd: list[str]) -> tuple[bool, str]:
    exe = shutil.which(cmd[0], path=os.environ.get("PATH", "") + ":/usr/sbin:/sbin")
    if exe is None:
        return False, f"{cmd[0]} not found"
    try:
        proc = subprocess.run(
            [exe, *cmd[1:]], capture_output=True, text=True, timeout=20, check=False
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        return False, f"{' '.join(cmd)}: {exc}"
    out = (proc.stderr or proc.stdout).strip()
    return proc.returncode == 0, out


def _is_up(channel: str) -> bool:
    try:
        return bool(int((_sysfs(channel) / "flags").read_text(), 16) & IFF_UP)
    except (OSError, ValueError):
        return False


def _raw_socket_ok(channel: str) -> tuple[bool, str]:
    if not hasattr(socket, "AF_CAN") or not hasattr(socket, "CAN_RAW"):
        return False, "this Python has no socket.AF_CAN"
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
            s.bind((channel,))
    except OSError as exc:
        return False, f"cannot bind a CAN_RAW socket to {channel}: {exc}"
    return True, ""


def probe_vcan(channel: str = VCAN_CHANNEL, create: bool = True) -> VcanState:
    """Find ``channel`` up and usable; as root (and ``create``), make it so."""
    if not sys.platform.startswith("linux"):
        return VcanState(False, f"SocketCAN needs Linux (this is {sys.platform})")
    root = create and hasattr(os, "geteuid") and os.geteuid() == 0
    created = False
    notes: list[str] = []
    if not _sysfs(channel).exists():
        if not root:
            why = "not root to create it" if create else "not created yet"
            return VcanState(False, f"no {channel} ({why})")
        ok, out = _run(["modprobe", "vcan"])
        if not ok:
            notes.append(f"modprobe vcan: {out or 'failed'}")
        ok, out = _run(["ip", "link", "add", "dev", channel, "type", "vcan"])
        if not ok:
            notes.append(f"ip link add dev {channel} type vcan: {out or 'failed'}")
            return VcanState(False, "; ".join(notes) or f"cannot create {channel}")
        created = True
    try:
        dev_type = int((_sysfs(channel) / "type").read_text())
    except (OSError, ValueError):
        dev_type = -1
    if dev_type != ARPHRD_CAN:
        return VcanState(False, f"{channel} exists but is not a CAN device (type {dev_type})")
    if not _is_up(channel):
        if not root:
            return VcanState(False, f"{channel} is down (not root to set it up)")
        ok, out = _run(["ip", "link", "set", "up", channel])
        if not ok or not _is_up(channel):
            return VcanState(False, f"ip link set up {channel}: {out or 'failed'}")
    ok, why = _raw_socket_ok(channel)
    if not ok:
        return VcanState(False, why)
    return VcanState(True, "", created)


@functools.cache
def vcan_state() -> VcanState:
    return probe_vcan(VCAN_CHANNEL)


def _kernel() -> str:
    return os.uname().release if hasattr(os, "uname") else sys.platform


def _unavailable(state: VcanState) -> None:
    """Skip (or, with CAN_HIL_REQUIRE_VCAN=1, fail) a test that needs vcan0."""
    if vcan_required():
        pytest.fail(
            f"{REQUIRE_ENV}=1 but no usable SocketCAN {VCAN_CHANNEL} on kernel {_kernel()}: "
            f"{state.reason}",
            pytrace=False,
        )
    pytest.skip(
        f"no SocketCAN {VCAN_CHANNEL} here ({state.reason}); run these tests in a "
        f"User-Mode-Linux guest with a real vcan0: {GUEST_HINT} (first time: "
        f"tools/vcan-guest --setup), or on a Linux host: sudo modprobe vcan; "
        f"sudo ip link add dev vcan0 type vcan; sudo ip link set up vcan0"
    )


# ------------------------------------------------------------- helpers --

_RCV_LINE = re.compile(r"^\s+(\S+)\s+[0-9A-Fa-f]+\s+[0-9A-Fa-f]+\s+[0-9A-Fa-f]+\s")


def can_receivers(channel: str = VCAN_CHANNEL) -> int | None:
    """Number of CAN receive filters the kernel holds for ``channel``.

    Read from /proc/net/can/rcvlist_*; None where that is not readable.  Lets
    a test wait until a freshly started listener (candump) is bound.
    """
    total = 0
    found = False
    for name in ("rcvlist_all", "rcvlist_fil", "rcvlist_inv", "rcvlist_eff", "rcvlist_sff"):
        try:
            text = Path("/proc/net/can", name).read_text()
        except OSError:
            continue
        found = True
        total += sum(
            1
            for line in text.splitlines()
            if (m := _RCV_LINE.match(line)) and m.group(1) == channel
        )
    return total if found else None


def wait_for_receivers(minimum: int, channel: str = VCAN_CHANNEL, timeout: float = 10.0) -> bool:
    """Wait until the kernel holds at least ``minimum`` receivers on ``channel``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        n = can_receivers(channel)
        if n is None:
            time.sleep(0.5)  # no /proc/net/can: give the listener a moment
            return True
        if n >= minimum:
            return True
        time.sleep(0.01)
    return False


# -------------------------------------------------------------- plugin --


class VcanPlugin:
    """The hooks and the fixture, as one object registered once per session."""

    def pytest_report_header(self, config):
        # passive: creating vcan0 is left to the first test that needs it
        if vcan_state.cache_info().currsize:
            state = vcan_state()
        else:
            state = probe_vcan(create=False)
        mode = f"{REQUIRE_ENV}=1" if vcan_required() else "skip if absent"
        if state.ok:
            how = "created by this session" if state.created else "present"
            return f"vcan: {VCAN_CHANNEL} up ({how}), kernel {_kernel()}, {mode}"
        return f"vcan: no usable {VCAN_CHANNEL}: {state.reason} ({mode})"

    @pytest.hookimpl(tryfirst=True)
    def pytest_runtest_setup(self, item):
        if item.get_closest_marker("vcan") is None:
            return
        state = vcan_state()
        if not state.ok:
            _unavailable(state)

    @pytest.fixture(scope="session")
    def vcan_channel(self) -> str:
        """The name of a SocketCAN interface that is up: "vcan0"."""
        state = vcan_state()
        if not state.ok:
            _unavailable(state)
        return VCAN_CHANNEL


def register(config: pytest.Config) -> None:
    """Register the plugin once, whoever calls first (conftest or root conftest)."""
    if config.pluginmanager.get_plugin(PLUGIN_NAME) is None:
        config.pluginmanager.register(VcanPlugin(), PLUGIN_NAME)
