"""Reading a bus log through the DBC: what crossed the bus, and when.

The emulator's log (bus.log) is what `candump -L` writes (python-can's
CanutilsLogWriter writes the same); read() takes any format can.logfile reads
(.log, .asc, .blf, .trc, ... by suffix).  Scene time 0 is LEAD_S after the
RunControl START frame in the log.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import can

from can_hil.can import frames as fr
from can_hil.can import logfile, sequence
from can_hil.can.frames import LEAD_S

# bits of a classic CAN data frame with an 11-bit ID and 8 data bytes, before stuffing
BITS_PER_FRAME = 111


@dataclass
class BusLog:
    frames: list[tuple[float, can.Message, fr.Decoded]]
    t0: float | None  # log timestamp of scene time 0
    released: list[tuple[float, int, bytes]] = field(default_factory=list)  # (ts, seq, data)
    delivered: list[tuple[float, int, bytes]] = field(default_factory=list)  # on 0x081
    errors: Counter = field(default_factory=Counter)
    # full vehicle: the same per corner, from SensorSample<c> / SensorSampleDelivered<c>
    corner_released: dict[str, list[tuple[float, int, bytes]]] = field(default_factory=dict)
    corner_delivered: dict[str, list[tuple[float, int, bytes]]] = field(default_factory=dict)

    def corner(self, c: str) -> BusLog:
        """The log as one corner's data path saw it (delivery.delivery_check takes it)."""
        return BusLog(
            self.frames,
            self.t0,
            list(self.corner_released.get(c, [])),
            list(self.corner_delivered.get(c, [])),
            self.errors,
        )

    def counts(self) -> Counter:
        return Counter(d.name or f"0x{m.arbitration_id:X}" for _, m, d in self.frames)


def _view(m: can.Message) -> can.Message:
    """An authenticated CAN FD frame is read through its classic part (no key here)."""
    from can_hil.can import secured

    if m.is_fd and m.arbitration_id in secured.SECURED_IDS:
        return secured.classic_view(m)
    return m


def read(path: str | Path) -> BusLog:
    frames = []
    t0 = None
    log = BusLog([], None)
    last_rel: int | None = None
    last_del: int | None = None
    last: dict[tuple[str, str], int | None] = {}
    corner_of = {
        fr.corner_name(base, c): (base, c)
        for base in (fr.SENSOR_SAMPLE, fr.SENSOR_SAMPLE_DELIVERED)
        for c in fr.CORNERS
    }
    for m in logfile.read(path):
        d = fr.decode(_view(m))
        frames.append((m.timestamp, m, d))
        if not d.ok:
            log.errors[d.error.value if d.error else "?"] += 1
            continue
        if d.name == fr.RUN_CONTROL and int(d["RunState"]) == fr.RunState.START and t0 is None:
            t0 = m.timestamp + LEAD_S
        elif d.name == fr.SENSOR_SAMPLE:
            last_rel = sequence.unwrap_seq(int(d["Seq"]), last_rel)
            log.released.append((m.timestamp, last_rel, bytes(m.data)))
        elif d.name == fr.SENSOR_SAMPLE_DELIVERED:
            last_del = sequence.unwrap_seq(int(d["Seq"]), last_del)
            log.delivered.append((m.timestamp, last_del, bytes(m.data)))
        elif d.name in corner_of:
            base, c = corner_of[d.name]
            q = last[base, c] = sequence.unwrap_seq(int(d["Seq"]), last.get((base, c)))
            side = log.corner_released if base == fr.SENSOR_SAMPLE else log.corner_delivered
            side.setdefault(c, []).append((m.timestamp, q, bytes(m.data)))
    log.frames, log.t0 = frames, t0
    return log


def busload(log: BusLog, bitrate: float = 500_000.0, data_bitrate: float = 2e6) -> dict:
    """Frames per second by message and the bus load they make at `bitrate` (bit/s).

    A classic 8-byte frame counts 111 bits at `bitrate`; a CAN FD frame (the
    authenticated data path) its arbitration bits at `bitrate` and its data phase at
    `data_bitrate` (bit-rate switch), both before dynamic stuffing (can.secoc.frame_time_s).
    """
    from can_hil.can.secoc import frame_time_s

    span = log.frames[-1][0] - log.frames[0][0] if len(log.frames) >= 2 else 0.0
    if not span > 0:  # fewer than two frames, or all at one instant: no rate to give
        return {"frames": len(log.frames)}
    per = log.counts()
    busy: dict[str, float] = {}
    for _, m, d in log.frames:
        fd = bool(m.is_fd)
        t = frame_time_s(len(m.data) if fd else 8, fd, bitrate, data_bitrate if fd else bitrate)
        key = d.name or f"0x{m.arbitration_id:X}"
        busy[key] = busy.get(key, 0.0) + t
    return {
        "frames": len(log.frames),
        "span_s": span,
        "frames_per_s": {k: v / span for k, v in sorted(per.items())},
        "bus_load_percent": {k: 100 * busy.get(k, 0.0) / span for k in sorted(per)},
        "total_bus_load_percent": 100 * sum(busy.values()) / span,
        "bitrate_bit_s": bitrate,
        "data_bitrate_bit_s": data_bitrate,
        "fd_frames": sum(1 for _, m, _ in log.frames if m.is_fd),
        "bits_per_frame": BITS_PER_FRAME,
    }
