"""The lock-step virtual clock's protocol (emulator/vclock.py) without processes or root.

Nodes are threads here, each with its VirtualClock on one end of a socketpair and a
python-can in-process `virtual` bus (in order, like vcan); the master runs them.
"""

from __future__ import annotations

import socket
import threading

import can
import pytest

from can_hil.emulator.vclock import START_NS, VirtualClock, VirtualClockError, VirtualMaster


def _pair(vm: VirtualMaster, role: str) -> VirtualClock:
    ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    vm.add(role, ours, lambda: True)
    return VirtualClock(theirs.detach(), role)


def _bus(channel: str) -> can.BusABC:
    return can.Bus(interface="virtual", channel=channel, receive_own_messages=False)


def _run(vm: VirtualMaster, *bodies) -> list[BaseException]:
    errors: list[BaseException] = []

    def wrap(f):
        def go() -> None:
            try:
                f()
            except BaseException as exc:  # reported by the test
                errors.append(exc)

        return go

    threads = [threading.Thread(target=wrap(b), daemon=True) for b in bodies]
    for t in threads:
        t.start()
    try:
        vm.run()
    except VirtualClockError as exc:
        errors.append(exc)
        for nd in vm.nodes:  # the orchestrator then ends the nodes: here, their channel
            nd.sock.close()
    for t in threads:
        t.join(timeout=10)
    return errors


def test_a_frame_is_dated_by_the_instant_it_was_sent_and_steps_interleave():
    vm = VirtualMaster()
    a, b = _pair(vm, "sensor"), _pair(vm, "shaper")
    got: list[tuple[float, int, float]] = []
    steps: list[tuple[str, int]] = []
    buses: list = []

    def sender() -> None:
        bus = a.bus(_bus("t1"))
        buses.append(bus)
        for k in range(1, 4):
            a.sleep_until(START_NS / 1e9 + k * 1e-3)
            steps.append(("sensor", a.T))
            bus.send(can.Message(arbitration_id=0x80 + k, data=b"\x01", is_extended_id=False))
        a.close()

    def receiver() -> None:
        bus = b.bus(_bus("t1"))
        buses.append(bus)
        while len(got) < 3:
            m = bus.recv(timeout=1.0)  # wakes at the frame, in the sender's instant
            if m is not None:
                got.append((m.timestamp, m.arbitration_id, b.now()))
                steps.append(("shaper", b.T))
        b.close()

    assert _run(vm, sender, receiver) == []
    for bus in buses:
        bus.shutdown()
    for k, (ts, fid, now) in enumerate(got, start=1):
        assert fid == 0x80 + k
        assert ts == now == (START_NS + k * 1_000_000) / 1e9  # received in the same instant
    # the receiver ran after the sender at each instant (a delta cycle), in that order
    assert steps == [(r, START_NS + k * 1_000_000) for k in (1, 2, 3) for r in ("sensor", "shaper")]
    assert vm.frames == 3


def test_every_node_waiting_for_a_frame_nobody_sends_is_a_deadlock_not_a_hang():
    vm = VirtualMaster()
    a = _pair(vm, "shaper")

    def waiter() -> None:
        with a.bus(_bus("t2")):
            a.recv(timeout=None)

    errors = _run(vm, waiter)
    assert any("deadlock" in str(e) and "shaper" in str(e) for e in errors), errors


def test_a_node_that_dies_mid_run_is_named():
    vm = VirtualMaster()
    a = _pair(vm, "rig")

    def dies() -> None:
        a.bus(_bus("t3")).shutdown()
        a.sleep_until(START_NS / 1e9 + 1e-3)
        a.closed = True  # no EXIT: as a killed process
        a.sock.close()

    errors = _run(vm, dies)
    assert any("the rig died" in str(e) for e in errors), errors


def test_instants_round_to_the_same_nanosecond():
    from can_hil.emulator.vclock import to_ns

    t0, dt, h = 1.5, 0.001, 0.02
    for i in range(0, 500, 7):
        k = i * round(h / dt)
        assert to_ns(t0 + 0.5 * dt + k * dt) == to_ns(t0 + i * h + 0.5 * dt)
    with pytest.raises(VirtualClockError):
        c = VirtualClock(socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)[1].detach())
        c.closed = True
        c.sleep_until(5.0)
