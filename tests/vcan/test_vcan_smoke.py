"""Smoke tests of the vcan tier: real SocketCAN, real can-utils candump, python-can.

They run where vcan0 exists (a Linux host, or the UML guest of
tools/vcan-guest) and are skipped elsewhere, or fail with
CAN_HIL_REQUIRE_VCAN=1; see tests/vcan/plugin.py and docs/vcan.md.
"""

from __future__ import annotations

import select
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import can
import pytest

from .plugin import ARPHRD_CAN, IFF_UP, can_receivers, vcan_required, wait_for_receivers

pytestmark = pytest.mark.vcan

N_FRAMES = 20


def _candump() -> str:
    exe = shutil.which("candump")
    if exe is None:
        msg = "candump not found (Debian package can-utils: apt-get install can-utils)"
        if vcan_required():
            pytest.fail(msg, pytrace=False)
        pytest.skip(msg)
    return exe


def _frames() -> list[can.Message]:
    """20 frames: standard and extended ids, every DLC 0..8, distinct data."""
    frames = []
    for i in range(N_FRAMES):
        extended = i % 2 == 1
        arb_id = (0x18DA0000 + i) if extended else (0x100 + i)
        dlc = i % 9
        data = bytes((i * 16 + k) & 0xFF for k in range(dlc))
        frames.append(can.Message(arbitration_id=arb_id, is_extended_id=extended, data=data))
    return frames


def test_vcan0_is_a_real_socketcan_device(vcan_channel):
    sysfs = Path("/sys/class/net", vcan_channel)
    assert int((sysfs / "type").read_text()) == ARPHRD_CAN
    assert int((sysfs / "flags").read_text(), 16) & IFF_UP
    ip = shutil.which("ip") or "/usr/sbin/ip"
    out = subprocess.run(
        [ip, "-d", "link", "show", vcan_channel], capture_output=True, text=True, check=True
    ).stdout
    assert "link/can" in out and "vcan" in out, out


def test_candump_records_all_frames_sent_with_python_can(vcan_channel, tmp_path):
    candump = _candump()
    log = tmp_path / "candump.log"
    before = can_receivers(vcan_channel) or 0
    with open(log, "w") as out:
        proc = subprocess.Popen([candump, "-L", vcan_channel], stdout=out, stderr=subprocess.PIPE)
    try:
        assert wait_for_receivers(before + 1, vcan_channel), "candump never bound to vcan0"
        assert proc.poll() is None, proc.stderr.read().decode()
        sent = _frames()
        with can.Bus(interface="socketcan", channel=vcan_channel) as bus:
            for msg in sent:
                bus.send(msg, timeout=1.0)
        # candump flushes each line; wait until all 20 are on disk
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and log.read_text().count("\n") < N_FRAMES:
            time.sleep(0.02)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)  # candump's own clean stop
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        err = proc.stderr.read().decode()
        proc.stderr.close()

    text = log.read_text()
    assert text.count("\n") == N_FRAMES, f"candump wrote:\n{text}\nstderr: {err}"
    recorded = list(can.LogReader(log))
    assert len(recorded) == N_FRAMES, text
    stamps = [m.timestamp for m in recorded]
    assert stamps == sorted(stamps), "candump timestamps out of order"
    for want, got in zip(sent, recorded, strict=True):
        assert got.channel == vcan_channel
        assert got.arbitration_id == want.arbitration_id
        assert got.is_extended_id == want.is_extended_id
        assert got.dlc == want.dlc
        assert bytes(got.data) == bytes(want.data)
        assert not got.is_remote_frame and not got.is_error_frame


_ECHO_CHILD = textwrap.dedent(
    """
    import sys
    import can

    channel, n = sys.argv[1], int(sys.argv[2])
    filters = [{"can_id": 0x123, "can_mask": 0x7FF, "extended": False}]
    with can.Bus(interface="socketcan", channel=channel, can_filters=filters) as bus:
        print("ready", flush=True)
        for _ in range(n):
            msg = bus.recv(timeout=20.0)
            if msg is None:
                sys.exit("child: no frame within 20 s")
            reply = bytes((b + 1) & 0xFF for b in msg.data)
            bus.send(can.Message(arbitration_id=0x321, is_extended_id=False, data=reply))
    print("done", n, flush=True)
    """
)


def test_two_processes_exchange_frames(vcan_channel):
    n = 10
    child = subprocess.Popen(
        [sys.executable, "-c", _ECHO_CHILD, vcan_channel, str(n)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        ready, _, _ = select.select([child.stdout], [], [], 60.0)
        assert ready, "child never got ready"
        assert child.stdout.readline().strip() == "ready", child.stderr.read()
        filters = [{"can_id": 0x321, "can_mask": 0x7FF, "extended": False}]
        with can.Bus(interface="socketcan", channel=vcan_channel, can_filters=filters) as bus:
            for i in range(n):
                data = bytes((i + k) & 0xFF for k in range(8))
                bus.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=data))
                reply = bus.recv(timeout=10.0)
                assert reply is not None, f"no reply to frame {i}"
                assert reply.arbitration_id == 0x321
                assert bytes(reply.data) == bytes((b + 1) & 0xFF for b in data)
        out, err = child.communicate(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
            child.communicate()
    assert child.returncode == 0, err
    assert out.strip() == f"done {n}", out
