"""The CAN bus delay law: a sample's delay = base latency + modeled queueing + transmission.

`[network] delay = "canbus"` in a scenario (model/scenario.py) selects it for
`can-hil simulate` (CanBusDelay, BoundedDelay's interface) and `can-hil run`
(the shaper, emulator/canbus_shaper.py, on the same model and configuration).

The sample (SensorSample, ID 0x080) is queued on the modeled bus (can.busmodel)
at its sampling instant + `base_latency_s`, which stands for the sensor ECU's
conversion and trigger computation and a gateway's store-and-forward before
the transmit request (constant; default tau_m).  Its delay ends when the
receivers take the frame (end of EOF).  The bus also carries a synthetic
periodic background (busmodel.make_background, `background_load` of the
nominal bit rate) and the DBC's own cyclic frames.  Offline those are
synthetic stand-ins (DBC cycle times, fixed phases, zero payloads; the
sample has its worst-case length, its bytes being unknown here); in
the emulator the shaper puts every frame it sees on the real bus on the
model instead (injected ones included).

Before any run, the response-time analysis (can.rta, Davis et al. 2007) of
the sample among the background and the DBC's frames must show
base + R <= tau_M, else InputError: a configuration whose delays can exceed
tau_M is refused before it runs.  A sample that would still complete after
sampling instant + tau_M (only possible with traffic outside the analysis,
e.g. a flood) is aborted by the sender's transmit timeout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from can_hil.can import busmodel as bm
from can_hil.can import frames as fr
from can_hil.can.rta import Response, Stream, response_time
from can_hil.control.controller import check_network
from can_hil.control.delay import arrival_steps, grid_bounds
from can_hil.errors import InputError
from can_hil.model.network import CanBusConfig

# the emulator's own frames, never on the modeled bus: the shaper's re-emission of a
# sample stands for the end of that sample's one transmission (the quarter car's and
# every corner's SensorSampleDelivered<c>)
NOT_ON_BUS = tuple(
    fr.frame_id(fr.corner_name(fr.SENSOR_SAMPLE_DELIVERED, c)) for c in (None, *fr.CORNERS)
)
SECOC_SYNC_PERIOD_S = 1.0
#: the full vehicle's sample frames SensorSample<c>, in CORNERS order (0x082 .. 0x088)
CORNER_SAMPLE_IDS = tuple(fr.frame_id(fr.corner_name(fr.SENSOR_SAMPLE, c)) for c in fr.CORNERS)


def _is_corner_frame(name: str) -> bool:
    return name.endswith(fr.CORNERS)


def bus_timing(cfg: CanBusConfig) -> bm.BusTiming:
    """The bit rates of a [network] canbus configuration."""
    return bm.BusTiming(cfg.bitrate, cfg.data_bitrate)


def dbc_frames(
    secoc: bool = False, full: bool = False
) -> list[tuple[int, str, int, bool, float | None]]:
    """(ID, name, bytes, FD, cycle time s or None) of the DBC's frames on the modeled bus.

    The quarter car's bus carries its own frames (SensorSample, SensorAlive,
    ActuatorStatus) and RunControl; the full vehicle's (full=True) the four corners'
    SensorSample<c>, SensorAlive<c>, ActuatorStatus<c> and RunControl: what the
    emulator's nodes send in either case."""
    out = []
    sec = {}
    if secoc:
        path = Path(fr.dbc_path()).with_name("can_hil_secoc.dbc")
        sec = {m.frame_id: m for m in fr.load_db(path).messages}
    for m in fr.load_db().messages:
        if m.frame_id in NOT_ON_BUS:
            continue
        if m.frame_id != fr.ID_RUN_CONTROL and _is_corner_frame(m.name) != full:
            continue
        cyc = m.cycle_time / 1000 if m.cycle_time else None
        s = sec.get(m.frame_id)
        out.append((m.frame_id, m.name, s.length if s else m.length, s is not None, cyc))
    for fid, s in sec.items():
        if fid not in {o[0] for o in out} and fid not in NOT_ON_BUS:
            out.append((fid, s.name, s.length, True, SECOC_SYNC_PERIOD_S))
    return out


def dbc_ids(secoc: bool = False) -> list[int]:
    """Every identifier of the DBC (and of the SecOC DBC): never used by the background."""
    ids = {m.frame_id for m in fr.load_db().messages}
    if secoc:
        path = Path(fr.dbc_path()).with_name("can_hil_secoc.dbc")
        ids |= {m.frame_id for m in fr.load_db(path).messages}
    return sorted(ids)


def _c(n: int, fd: bool, timing: bm.BusTiming) -> float:
    return bm.worst_case_bits(n, fd=fd, brs=fd).time_s(timing)


@dataclass(frozen=True)
class Analysis:
    """The pre-run analysis of the sample's delay (s) against [tau_m, tau_M]."""

    response: Response
    base_s: float
    best_delay_s: float
    worst_delay_s: float
    tau_m: float
    tau_M: float
    background_load: float  # measured from the generated set's exact frames (fraction)
    background_messages: int
    frame: str = fr.SENSOR_SAMPLE  # the analysed frame's DBC name
    can_id: int = fr.ID_SENSOR_SAMPLE

    def line(self) -> str:
        who = "" if self.frame == fr.SENSOR_SAMPLE else f"{self.frame} ({self.can_id:#05x}) "
        return (
            f"CAN bus model: {who}sample delay {1e3 * self.best_delay_s:.3f} .. "
            f"{1e3 * self.worst_delay_s:.3f} ms (base {1e3 * self.base_s:.3f} ms + worst-case "
            f"response {1e3 * self.response.r_s:.3f} ms, Davis et al. 2007) against "
            f"[{1e3 * self.tau_m:g}, {1e3 * self.tau_M:g}] ms; background "
            f"{100 * self.background_load:.1f} % ({self.background_messages} messages)"
        )

    def as_dict(self) -> dict[str, Any]:
        return {
            "worst_case_response_s": self.response.r_s,
            "blocking_s": self.response.blocking_s,
            "busy_period_s": self.response.busy_s,
            "base_latency_s": self.base_s,
            "best_delay_s": self.best_delay_s,
            "worst_delay_s": self.worst_delay_s,
            "background_load": self.background_load,
            "background_messages": self.background_messages,
            "frame": self.frame,
            "can_id": self.can_id,
            "source": "Davis, Burns, Bril, Lukkien 2007, eqs. (5)-(10)",
        }


class CanBusDelay:
    """BoundedDelay's interface (schedule, schedule_steps) on the CAN bus model.

    Raises InputError at construction when the analysis cannot show the delays
    inside [tau_m, tau_M] (the line names the numbers)."""

    FULL = False  # the quarter car's frames (VehicleBusDelay: the four corners')

    def __init__(
        self,
        cfg: CanBusConfig,
        h: float,
        tau_m: float,
        tau_M: float,
        seed: int = 0,
        secoc: bool = False,
    ) -> None:
        check_network(h, tau_m, tau_M)
        self.cfg, self.h, self.tau_m, self.tau_M, self.seed = cfg, h, tau_m, tau_M, seed
        self.timing = bus_timing(cfg)
        self.base = tau_m if cfg.base_latency_s is None else cfg.base_latency_s
        self.frames = dbc_frames(secoc, full=self.FULL)
        self.names = {f[0]: f[1] for f in self.frames}
        self.background = bm.make_background(
            cfg.background_load,
            self.timing,
            seed,
            cfg.background_ids,
            exclude=dbc_ids(secoc),
            jitter_fraction=cfg.background_jitter,
        )
        self.sample_ids = CORNER_SAMPLE_IDS if self.FULL else (fr.ID_SENSOR_SAMPLE,)
        by_id = {f[0]: f for f in self.frames}
        # (bytes, FD) and worst-case length of each sample frame, by ID
        self.size_by_id = {i: (by_id[i][2], by_id[i][3]) for i in self.sample_ids}
        self.bits_by_id = {
            i: bm.worst_case_bits(n, fd=fd, brs=fd) for i, (n, fd) in self.size_by_id.items()
        }
        self.sample_size = self.size_by_id[self.sample_ids[0]]
        self.sample_bits = self.bits_by_id[self.sample_ids[0]]
        self.analyses = self._analyse()
        self.analysis = max(self.analyses, key=lambda a: a.worst_delay_s)
        self.last_arrival = -math.inf
        # offline: the bus with the background and stand-ins of the DBC's cyclic frames
        self.bus = bm.CanBus()
        stand_in = [
            bm.PeriodicFrame(fid, cyc, bytes(n), offset_s=(0.37 * i) % cyc, fd=fd)
            for i, (fid, _, n, fd, cyc) in enumerate(self.frames)
            if cyc is not None
        ]
        self._bg = bm.background_frames(self.background + stand_in, self.timing, seed)
        self._next = next(self._bg, None)
        self.busy_by_frame: dict[str, float] = {}  # s of bus time per DBC name / background
        self.count_by_frame: dict[str, int] = {}
        self.account_until = math.inf  # transmissions starting later are not counted

    def _analyse(self) -> list[Analysis]:
        t = self.timing
        streams = [
            Stream(fid, _c(n, fd, t), cyc if cyc is not None else self.h, 0.0, name)
            for fid, name, n, fd, cyc in self.frames
        ]
        streams += [
            Stream(m.can_id, m.worst_bits().time_s(t), m.period_s, m.jitter_s, f"bg{m.can_id:#x}")
            for m in self.background
        ]
        out = []
        for sid in self.sample_ids:
            m = next(s for s in streams if s.can_id == sid)
            try:
                r = response_time(m, streams, 1.0 / t.bitrate)
            except InputError as exc:  # no bound at all: the bus is overloaded
                raise InputError(f"network.delay canbus: {exc}") from None
            n, fd = self.size_by_id[sid]
            out.append(
                Analysis(
                    r,
                    self.base,
                    self.base + bm.best_case_bits(n, fd=fd, brs=fd).eof_s(t),
                    self.base + r.r_s,
                    self.tau_m,
                    self.tau_M,
                    bm.utilisation(self.background, t),
                    len(self.background),
                    m.name,
                    sid,
                )
            )
        over = [a for a in out if a.worst_delay_s > self.tau_M]
        if over:
            a = max(over, key=lambda a: a.worst_delay_s)
            who = "" if not self.FULL else f" of {a.frame} ({a.can_id:#05x})"
            also = [o.frame for o in over if o is not a]
            raise InputError(
                f"network.delay canbus: worst-case sample delay{who} "
                f"{1e3 * a.worst_delay_s:.3f} ms (base {1e3 * self.base:.3f} ms + response "
                f"{1e3 * a.response.r_s:.3f} ms, Davis et al. 2007) exceeds tau_M "
                f"{1e3 * self.tau_M:g} ms" + (f" (also {', '.join(also)})" if also else "")
            )
        if self.base < self.tau_m:
            raise InputError(
                f"network.base_latency_s {self.base:g} s is below tau_m {self.tau_m:g} s: "
                "delays could fall below tau_m"
            )
        return out

    def lines(self) -> list[str]:
        """The analysis, one line per analysed sample frame."""
        return [a.line() for a in self.analyses]

    def _fed_to(self, t: float) -> None:
        while self._next is not None and self._next.t_queue <= t:
            self.bus.queue(self._next)
            self._next = next(self._bg, None)

    def _advance(self, until: float) -> list[bm.Transmission]:
        """bus.advance with the bus time of every transmission counted per frame."""
        out = self.bus.advance(until)
        for tr in out:
            if tr.start < self.account_until:
                k = self.names.get(tr.frame.can_id, "background")
                self.busy_by_frame[k] = self.busy_by_frame.get(k, 0.0) + tr.frame.duration_s
                self.count_by_frame[k] = self.count_by_frame.get(k, 0) + 1
        return out

    def bus_load(self, span_s: float) -> dict[str, Any]:
        """Bus load per frame (% of the nominal bit rate) over the run's span (s): each
        DBC frame by name, the background as one entry, and the total."""
        per = {k: 100 * v / span_s for k, v in sorted(self.busy_by_frame.items())}
        return {
            "bus_load_percent": per,
            "frames": dict(sorted(self.count_by_frame.items())),
            "total_bus_load_percent": sum(per.values()),
            "span_s": span_s,
            "bitrate_bit_s": self.timing.bitrate,
            "source": "the offline bus model's transmissions (exact lengths; samples worst case)",
        }

    def _sample_frame(self, can_id: int, send_time: float, tag: object) -> bm.Frame:
        b = self.bits_by_id[can_id]
        return bm.Frame(
            can_id,
            send_time + self.base,
            b.time_s(self.timing),
            b.eof_s(self.timing),
            deadline=send_time + self.tau_M,
            tag=tag,
        )

    def delay_of(self, send_time: float) -> float:
        """Modeled delay (s) of a sample taken at send_time (s), samples in time order."""
        f = self._sample_frame(fr.ID_SENSOR_SAMPLE, send_time, "sample")
        self.bus.queue(f)
        while True:
            horizon = max(f.t_queue, self.bus.free_at)
            self._fed_to(horizon)
            for tr in self._advance(horizon):
                if tr.frame is f:
                    return tr.received - send_time
            if any(a is f for a in self.bus.aborted):
                raise AssertionError("a sample aborted although the analysis bounds it")

    def schedule(self, send_time: float) -> tuple[float, float]:
        """(arrival time s, modeled delay s) for a sample taken at send_time (s)."""
        tau = self.delay_of(send_time)
        arrival = max(send_time + tau, self.last_arrival)
        self.last_arrival = arrival
        return arrival, tau

    def schedule_steps(self, send_step: int, dt: float) -> tuple[int, float]:
        """Same on a fixed-step grid (rounded, kept within the bounds' grid points)."""
        tau = self.delay_of(send_step * dt)
        lo, hi = grid_bounds(self.tau_m, self.tau_M, dt)
        arrival = int(arrival_steps(send_step, tau, dt, lo, hi, self.last_arrival))
        self.last_arrival = arrival
        return arrival, tau


class VehicleBusDelay(CanBusDelay):
    """The full vehicle's four corners on one modeled bus (sim/vehicle.py).

    Every corner's released sample is queued as its own SensorSample<c> (IDs
    0x082, 0x084, 0x086, 0x088, worst-case length) at its instant + the base
    latency; the four corners' frames of one instant arbitrate with each other
    (FL first) and with the background and the stand-ins of the corners'
    SensorAlive<c>, ActuatorStatus<c> and RunControl.  The response-time
    analysis runs per corner (a corner's interference includes the corners
    of lower ID); any corner's worst case beyond tau_M is refused.

    Use: `offer` every sample of one instant, then `advance` to just before the
    next instant's frames can be queued; the transmissions decided by then come
    back with their delays.  Deciding arbitrations only up to that horizon keeps
    the model exact when a frame waits past the next instant (a lower ID queued
    then goes first)."""

    FULL = True

    def offer(self, corner: int, send_time: float, tag: object = None) -> None:
        """Queue corner `corner`'s (index into CORNERS) sample taken at send_time (s)."""
        self.bus.queue(
            self._sample_frame(CORNER_SAMPLE_IDS[corner], send_time, (corner, send_time, tag))
        )

    def advance(self, until: float) -> list[tuple[int, float, Any, float]]:
        """Decide every arbitration starting by `until` (s; all frames queued by then must
        be offered): [(corner, send time s, tag, delay s)] of the samples sent, in the
        order they were transmitted."""
        self._fed_to(until)
        out = []
        for tr in self._advance(until):
            if isinstance(tr.frame.tag, tuple):
                j, sent, tag = tr.frame.tag
                out.append((j, sent, tag, tr.received - sent))
        if any(isinstance(a.tag, tuple) for a in self.bus.aborted):
            raise AssertionError("a sample aborted although the analysis bounds it")
        return out
