"""`can-hil dump`: every frame decoded through the DBC, with delays and inter-event times."""

from __future__ import annotations

from pathlib import Path

import can

from can_hil.can import frames as fr
from can_hil.can import logfile, sequence
from can_hil.can.bus import open_bus
from can_hil.can.frames import LEAD_S
from can_hil.errors import InputError


class Dumper:
    def __init__(self, h: float) -> None:
        self.h = h
        self.t0: float | None = None
        self.last_rel: float | None = None
        self.seq_rel: int | None = None
        self.seq_del: int | None = None

    def line(self, m: can.Message) -> str:
        from can_hil.can import secured

        sec = m.is_fd and m.arbitration_id in secured.SECURED_IDS
        d = fr.decode(secured.classic_view(m) if sec else m)
        ts = m.timestamp
        sep = "##1" if m.is_fd else "#"
        head = f"({ts:.6f}) {m.arbitration_id:03X}{sep}{bytes(m.data).hex().upper()}"
        if sec:
            head += f"  [SecOC FV {bytes(m.data)[8:10].hex()} MAC {bytes(m.data)[10:20].hex()}]"
        if m.is_fd and m.arbitration_id == secured.ID_SECOC_SYNC:
            fv = int.from_bytes(bytes(m.data)[:8], "big")
            return f"{head}  SecOC sync FV={fv} (authenticated freshness resynchronisation)"
        if not d.ok:
            return f"{head}  REJECTED {d.error.value if d.error else '?'}: {d.detail}"
        sig = {k: v for k, v in d.signals.items() if k not in ("Crc",)}
        extra = ""
        if d.name == fr.RUN_CONTROL and int(d["RunState"]) == fr.RunState.START:
            self.t0 = ts + LEAD_S
        elif d.name == fr.SENSOR_SAMPLE:
            self.seq_rel = sequence.unwrap_seq(int(d["Seq"]), self.seq_rel)
            if self.last_rel is not None:
                extra = f"  inter-event {1e3 * (ts - self.last_rel):.1f} ms"
            self.last_rel = ts
        elif d.name == fr.SENSOR_SAMPLE_DELIVERED:
            self.seq_del = sequence.unwrap_seq(int(d["Seq"]), self.seq_del)
            if self.t0 is not None:
                delay = ts - (self.t0 + self.seq_del * self.h)
                extra = f"  delay {1e3 * delay:.2f} ms"
        body = " ".join(
            f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in sig.items()
        )
        return f"{head}  {d.name} {body}{extra}"


def dump_log(path: Path, h: float, limit: int | None = None) -> int:
    if not path.is_file():
        raise InputError(f"no such log file: {path}")
    dm = Dumper(h)
    for i, m in enumerate(logfile.read(path)):
        if limit is not None and i >= limit:
            break
        print(dm.line(m), flush=True)
    return 0


def dump_live(h: float, limit: int | None = None) -> int:
    dm = Dumper(h)
    n = 0
    with open_bus() as bus:
        try:
            for m in bus:
                print(dm.line(m), flush=True)
                n += 1
                if limit is not None and n >= limit:
                    break
        except KeyboardInterrupt:
            pass
    return 0
