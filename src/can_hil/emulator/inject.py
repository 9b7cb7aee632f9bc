"""Fault injector: a bus node that sends malformed and out-of-sequence frames.

At scene time `at` it takes the last genuine SensorSampleDelivered frame it
saw and sends, 30 ms apart: an unknown ID, a wrong DLC, a corrupted payload
(E2E CRC fails), a frame whose value is out of the DBC range (valid CRC),
the genuine frame again (a repeated sequence number), and a plausible next
sample whose E2E counter jumps ahead (frames lost).  None of them may reach the controller.
Values are built through cantools and the E2E library like every frame.
(A non-finite value cannot be carried: every signal is an integer on the bus.)
"""

from __future__ import annotations

import time

import can
from e2e import p02

from can_hil.can import frames as fr
from can_hil.can.bus import open_bus
from can_hil.emulator.node import log, ready, wait_for_start
from can_hil.emulator.realtime import clock, sleep_until

KINDS = (
    "unknown_id",
    "wrong_dlc",
    "e2e_crc",
    "out_of_range",
    "e2e_counter_repeated",
    "e2e_counter_wrong_sequence",
)


def _protected(signals: dict, counter: int) -> bytes:
    spec = fr._spec(fr.SENSOR_SAMPLE_DELIVERED)
    data = bytearray(
        spec.message.encode({**signals, "Crc": 0, "Counter": counter}, strict=False, scaling=True)
    )
    assert spec.data_id_list is not None  # the DBC protects SensorSampleDelivered
    p02.e2e_p02_protect(data, spec.data_id_list, length=len(data), increment_counter=False)
    return bytes(data)


def bad_frames(genuine: can.Message) -> list[tuple[str, can.Message]]:
    d = fr.decode(genuine)
    sig = dict(d.signals)
    c = int(sig["Counter"])
    data = bytes(genuine.data)
    fid = fr.ID_SENSOR_SAMPLE_DELIVERED
    corrupt = bytearray(data)
    corrupt[3] ^= 0x10

    def m(i: int, payload: bytes) -> can.Message:
        return can.Message(arbitration_id=i, data=payload, is_extended_id=False)

    return [
        ("unknown_id", m(0x7E0, data)),
        ("wrong_dlc", m(fid, data[:5])),
        ("e2e_crc", m(fid, bytes(corrupt))),
        ("out_of_range", m(fid, _protected({**sig, "BodyAccel": 52.0}, (c + 1) % 16))),
        ("seq_repeated", m(fid, data)),
        # a plausible next sample (sent 40 ms later, when its instant has passed) whose
        # alive counter jumps: only the E2E counter check can catch it
        (
            "e2e_counter_wrong_sequence",
            m(
                fid,
                _protected({**sig, "Seq": (int(sig["Seq"]) + 1) % fr.SEQ_MODULUS}, (c + 5) % 16),
            ),
        ),
    ]


def run_inject(at: float) -> int:
    clk = clock("inject")
    sleep_until, now = clk.sleep_until, clk.now  # noqa: F811 (real or virtual time)
    with clk.bus(open_bus()) as bus:
        ready("inject")
        t0, _ = wait_for_start(bus, clock=clk)
        sleep_until(t0 + at)
        while bus.recv(timeout=0) is not None:  # drop the backlog: build on fresh frames only
            pass
        # every bad frame is built from (the repeat is a copy of) the newest genuine
        # delivered frame seen so far: one is enough, so a quiet trigger cannot starve it
        newest: tuple[float, can.Message] | None = None
        give_up = now() + 10
        sent = 0
        while sent < len(KINDS):
            msg = bus.recv(timeout=0.03 if newest is None else 0)
            if msg is not None:
                if msg.arbitration_id == fr.ID_SENSOR_SAMPLE_DELIVERED and fr.decode(msg).ok:
                    newest = (now(), msg)
                continue
            if newest is None:
                if now() > give_up:
                    log("inject", "no genuine delivered frame within 10 s to build on: stopped")
                    return 1
                continue
            kind, frame = bad_frames(newest[1])[sent]
            if kind == "e2e_counter_wrong_sequence":  # its sampling instant must have passed
                sleep_until(newest[0] + 0.04)
            bus.send(frame)
            sent += 1
            log("inject", f"sent {kind} at scene {now() - t0:.3f} s")
            sleep_until(now() + 0.03)
    return 0


# --- attacks on the authenticated data path (can.secured): what a node that has the
# DBC but not the key can send.  Each is built from genuine secured frames it saw.

ATTACKS = ("forged_next", "replay", "flood", "heartbeat_spoof", "tampered")


def forged_next(genuine: can.Message) -> can.Message:
    """The next sample with a correct E2E CRC, next counter and next Seq; MAC guessed (zeros)."""
    from can_hil.can import secured

    view = secured.classic_view(genuine)
    sig = dict(fr.decode(view).signals)
    c = (int(sig["Counter"]) + 1) % fr.E2E_COUNTER_MODULUS
    payload = _protected({**sig, "Seq": (int(sig["Seq"]) + 1) % fr.SEQ_MODULUS}, c)
    rest = bytearray(bytes(genuine.data)[8:])
    fv = int.from_bytes(rest[:2], "big") + 1  # the next truncated freshness value
    rest[:2] = (fv & 0xFFFF).to_bytes(2, "big")
    rest[2:12] = bytes(10)
    return _fd(genuine.arbitration_id, payload + bytes(rest))


def tampered(genuine: can.Message, next_fv: bool = False) -> can.Message:
    """The genuine frame with one signal byte changed and the E2E CRC recomputed
    (next_fv: also claim the next freshness value, for a frame already delivered)."""
    data = bytearray(genuine.data)
    if next_fv:
        fv = (int.from_bytes(data[8:10], "big") + 1) & 0xFFFF
        data[8:10] = fv.to_bytes(2, "big")
    data[4] ^= 0x40  # SuspDefl bits
    head = bytearray(data[:8])
    spec = fr._spec(fr.SENSOR_SAMPLE_DELIVERED)
    assert spec.data_id_list is not None
    p02.e2e_p02_protect(head, spec.data_id_list, length=8, increment_counter=False)
    return _fd(genuine.arbitration_id, bytes(head) + bytes(data[8:]))


def heartbeat_spoof(genuine_alive: can.Message) -> can.Message:
    """SensorAlive 'running, nothing to send' with a valid E2E frame and a guessed MAC."""
    from can_hil.can import secured

    sig = dict(fr.decode(secured.classic_view(genuine_alive)).signals)
    c = (int(sig["Counter"]) + 1) % fr.E2E_COUNTER_MODULUS
    msg = fr.encode_sensor_alive(
        c, int(sig["CurrentSeq"]) + 5, int(sig["LastSeq"]), int(sig["ReleasedCount"])
    )
    rest = bytearray(bytes(genuine_alive.data)[8:])
    fv = int.from_bytes(rest[:2], "big") + 1  # a fresh-looking freshness value
    rest[:2] = (fv & 0xFFFF).to_bytes(2, "big")
    rest[2:12] = bytes(10)
    return _fd(fr.ID_SENSOR_ALIVE, bytes(msg.data) + bytes(rest))


def flood(n: int = 200) -> list[can.Message]:
    """Highest-priority frames (ID 0x000) back to back: starve the data path."""
    return [_fd(0x000, bytes(20)) for _ in range(n)]


def _fd(fid: int, data: bytes) -> can.Message:
    return can.Message(
        arbitration_id=fid, is_extended_id=False, is_fd=True, bitrate_switch=True, data=data
    )


def forged_as(genuine: can.Message) -> can.Message:
    """A SensorSampleDelivered claiming the same E2E counter, Seq and freshness as a genuine
    SensorSample the shaper has not delivered yet (so, to the actuator, the next ones);
    a valid E2E CRC over other values, MAC guessed (zeros)."""
    from can_hil.can import secured

    sig = dict(fr.decode(secured.classic_view(genuine)).signals)
    payload = _protected({**sig, "BodyAccel": -float(sig["BodyAccel"]) + 1.0}, int(sig["Counter"]))
    rest = bytearray(bytes(genuine.data)[8:])
    rest[2:12] = bytes(10)
    return _fd(fr.ID_SENSOR_SAMPLE_DELIVERED, payload + bytes(rest))


REPLAY_AGE_S = 2.0


def run_attacks(at: float, flood_n: int = 1000, flood_s: float = 0.5) -> int:
    """From scene time `at`, on the authenticated bus, each built on genuine frames seen:

    1. forged: as soon as the sensor releases a sample, a SensorSampleDelivered with its
       counter, Seq and freshness (the genuine copy is still in the shaper's delay);
    2. tampered: the next released sample with one byte changed (E2E CRC recomputed),
       sent as delivered before the shaper's genuine copy;
    3. replay of the first genuine delivered frame of the run (seconds old);
    4. a spoofed heartbeat; 5. a flood of top-priority frames for `flood_s`.
    Falls back to the newest delivered frame if the trigger stays quiet for 3 s."""
    from can_hil.can import secured

    with open_bus() as bus:
        ready("inject")
        t0, _ = wait_for_start(bus)
        early: can.Message | None = None
        early_t = 0.0
        newest: can.Message | None = None
        alive: can.Message | None = None
        todo = ["forged", "tampered"]
        give_up = t0 + at + 10
        while time.monotonic() < give_up and todo:
            msg = bus.recv(timeout=0.005)
            fresh = None
            if msg is not None and msg.is_fd:
                fid = msg.arbitration_id
                if fid == fr.ID_SENSOR_SAMPLE_DELIVERED:
                    newest = msg
                    if early is None:
                        early, early_t = msg, time.monotonic()
                elif fid == fr.ID_SENSOR_ALIVE:
                    alive = msg
                elif fid == fr.ID_SENSOR_SAMPLE:
                    fresh = msg
            late = time.monotonic() > t0 + at + 3
            if time.monotonic() < t0 + at or (fresh is None and not (late and newest)):
                continue
            base = fresh if fresh is not None else newest
            assert base is not None
            kind = todo.pop(0)
            if kind == "forged":
                frame = forged_as(base) if fresh is not None else forged_next(base)
            else:
                frame = (
                    tampered(secured.forward(base))
                    if fresh is not None
                    else tampered(base, next_fv=True)
                )
            bus.send(frame)
            log(
                "inject",
                f"sent {kind} ({'fresh' if fresh else 'stale'} base) at scene "
                f"{time.monotonic() - t0:.3f} s",
            )
        if early is None or alive is None:
            log("inject", "no genuine authenticated frames to build on: stopped")
            return 1
        for kind, frame in (("replay", early), ("heartbeat_spoof", heartbeat_spoof(alive))):
            # the replay goes out at least REPLAY_AGE_S after the genuine frame was seen
            sleep_until(max(time.monotonic() + 0.03, early_t + REPLAY_AGE_S * (kind == "replay")))
            bus.send(frame)
            log("inject", f"sent {kind} at scene {time.monotonic() - t0:.3f} s")
        end = time.monotonic() + flood_s
        n = 0
        for f in flood(flood_n):
            bus.send(f)
            n += 1
            sleep_until(time.monotonic() + flood_s / flood_n * 0.5)
            if time.monotonic() > end:
                break
        log("inject", f"sent flood of {n} frames (ID 0x000) in {flood_s} s")
        return 0


# --- a babbling node: top-priority frames that saturate the bus (`--inject flood@T1:T2`)

FLOOD_LOAD = 1.1  # of the nominal bit rate on the modeled bus: more than it can carry


def flood_frame() -> can.Message:
    """The longest frame there is: ID 0x000 (wins every arbitration), CAN FD, 64 zero
    bytes (maximal stuffing), no bit-rate switch: 683 bits, 1.37 ms at 500 kbit/s."""
    return can.Message(
        arbitration_id=0x000, is_extended_id=False, is_fd=True, bitrate_switch=False, data=bytes(64)
    )


def run_flood(t1: float, t2: float, bitrate: float = 500e3) -> int:
    """From scene time t1 to t2, flood frames at FLOOD_LOAD of the modeled bus (can.busmodel
    length at `bitrate`).  The emulated buses have no arbitration: only the shaper's CAN bus
    model (delay = "canbus") lets this flood starve the data path, as on a real bus."""
    from can_hil.can import busmodel

    frame = flood_frame()
    period = busmodel.message_bits(frame).time_s(busmodel.BusTiming(bitrate)) / FLOOD_LOAD
    clk = clock("inject")
    sleep_until = clk.sleep_until  # noqa: F811 (real or virtual time)
    with clk.bus(open_bus()) as bus:
        ready("inject")
        t0, _ = wait_for_start(bus, clock=clk)
        due = t0 + t1
        sleep_until(due)
        n = 0
        while due < t0 + t2:
            bus.send(frame)
            n += 1
            due += period
            sleep_until(due)
        log(
            "inject",
            f"sent flood of {n} frames (ID 0x000, FD 64 bytes, no BRS) every "
            f"{period * 1e3:.3f} ms from scene {t1} s to {t2} s",
        )
    return 0
