"""The shaper on the CAN bus model (`[network] delay = "canbus"`, control/busdelay.py).

Every frame the shaper sees on the real bus occupies the modeled bus
(can.busmodel.CanBus) at its own identifier with its exact length (heartbeats,
actuator status, run control, injected frames, a flood), beside the synthetic
periodic background.  A genuine SensorSample is queued at its sampling instant
+ the base latency and delivered (as SensorSampleDelivered, bytes unchanged)
when the model says its transmission ends; the modeled delay is logged as
the requested delay in shaper_delays.csv.

Observed frames enter the model OBSERVE_LAG_S after their reception: an
arbitration at model time T is decided once every frame queued by T has
been seen, so each delivery time is known at least that long before it is
due.  A sample the shaper sees later than base - lag after its instant (the
host stalled the sensor) is queued when seen, so its delay exceeds the
analysed one by that lateness (listed in shaper.json `queued_late_seqs`).
(The lag shifts the real frames against the sample by a constant; the base
latency already stands for an arbitrary constant.)

On the full vehicle (full=True) each corner's SensorSample<c> is queued on the
model at its own identifier (0x082 .. 0x088) at its instant + base, so the four
corners' samples of one instant arbitrate with each other (FL first), with
the corners' heartbeats and actuator status seen on the bus and with the
background; the analysis is VehicleBusDelay's, per corner.

A sample whose transmission could not end by its sampling instant + tau_M
(less the shaper's guard) is aborted, as a sender's transmit timeout would
(a TX deadline monitor cancelling the pending request in the controller's
mailbox; CAN itself never drops a queued frame): it is dropped and counted
(`dropped.tx_timeout`).  A sample that reaches the shaper
already too late for that (the sensor process was stalled by the host) is
dropped as `stale_on_arrival`.  Why not deliver it late: the
controller's guarantee assumes delays in [tau_m, tau_M], so a stale sample
would feed it data outside its design; a missing one is what the event-
triggered loop and the actuator's supervision already handle (the
heartbeat reports the release, the actuator sees the sample overdue).
"""

from __future__ import annotations

from collections import Counter

import can

from can_hil.can import busmodel as bm
from can_hil.can import frames as fr
from can_hil.control.busdelay import Analysis, CanBusDelay, VehicleBusDelay
from can_hil.emulator.shaper import GUARD_S, Shaper
from can_hil.model.network import CanBusConfig

OBSERVE_LAG_S = 0.002
MAX_SLEEP_S = 0.001  # wake at least this often: the model decides as time passes


def shaped_bounds(tau_m: float, tau_M: float, guard: float = GUARD_S) -> tuple[float, float]:
    """The bounds the shaper aims at: [tau_m + g, tau_M - g] (as for BoundedDelay)."""
    g = min(guard, (tau_M - tau_m) / 4)
    return tau_m + g, tau_M - g


def analyse(
    cfg: CanBusConfig,
    h: float,
    tau_m: float,
    tau_M: float,
    seed: int,
    secoc: bool,
    full: bool = False,
) -> CanBusDelay:
    """The shaper's delay law with its analysis; InputError when it cannot hold tau_M
    (full: the four corners' samples, each analysed)."""
    lo, hi = shaped_bounds(tau_m, tau_M)
    if full:
        return VehicleBusDelay(cfg, h, lo, hi, seed=seed, secoc=secoc)
    return CanBusDelay(cfg, h, lo, hi, seed=seed, secoc=secoc)


class CanBusShaper(Shaper):
    max_sleep = MAX_SLEEP_S

    def __init__(
        self,
        h: float,
        tau_m: float,
        tau_M: float,
        seed: int,
        t0: float,
        cfg: CanBusConfig,
        secoc: bool = False,
        time_base: str = "seq",
        full: bool = False,
    ) -> None:
        super().__init__(h, tau_m, tau_M, seed, t0, time_base)
        self.full = full
        self.law = analyse(cfg, h, tau_m, tau_M, seed, secoc, full)
        self.timing = self.law.timing
        self.bus = bm.CanBus()
        self._bg = bm.background_frames(self.law.background, self.timing, seed, t0=t0)
        self._next = next(self._bg, None)
        self.modeled: Counter[str] = Counter()
        self.sample_delays: list[float] = []
        self.queued_late: list[int] = []  # samples queued after instant + base (host stalls)
        self.queued_late_corner: dict[str, list[int]] = {}  # the same per full-vehicle corner

    @property
    def analysis(self) -> Analysis:
        return self.law.analysis

    def _frame(self, msg: can.Message, t: float, **kw) -> bm.Frame:
        b = bm.message_bits(msg)
        return bm.Frame(msg.arbitration_id, t, b.time_s(self.timing), b.eof_s(self.timing), **kw)

    def observe(self, msg: can.Message, rx: float) -> None:
        """A frame seen on the real bus: onto the model (samples via `offer`)."""
        if msg.is_error_frame or fr.corner_of_id(msg.arbitration_id, fr.SENSOR_SAMPLE)[0]:
            return
        self.bus.queue(self._frame(msg, rx + OBSERVE_LAG_S))
        self.modeled[f"0x{msg.arbitration_id:03X}"] += 1

    def _enqueue(self, msg, fwd, seq: int, sent: float, rx: float) -> None:
        t_q = max(sent + self.law.base, rx + OBSERVE_LAG_S)
        if t_q > sent + self.law.base:  # seen later than base - lag after its instant
            _, corner = fr.corner_of_id(msg.arbitration_id, fr.SENSOR_SAMPLE)
            if corner is None:
                self.queued_late.append(seq)
            else:
                self.queued_late_corner.setdefault(corner, []).append(seq)
        deadline = sent + self.law.tau_M
        f = self._frame(msg, t_q, deadline=deadline, tag=(fwd, seq, sent))
        self.modeled[f"0x{msg.arbitration_id:03X}"] += 1
        if t_q + f.eof_s > deadline:  # the sensor sent it this late (a host stall)
            self._drop("stale_on_arrival")
            self.bus.queue(bm.Frame(f.can_id, t_q, f.duration_s, f.eof_s))  # still sent
            return
        self.bus.queue(f)

    def _enqueue_corner(self, corner: str, fwd: can.Message, seq: int, sent: float, rx: float):
        """A full-vehicle corner's sample: on the model at its own ID (SensorSample<c>)."""
        sid = fr.frame_id(fr.corner_name(fr.SENSOR_SAMPLE, corner))
        msg = can.Message(arbitration_id=sid, data=fwd.data, is_extended_id=False)
        self._enqueue(msg, fwd, seq, sent, rx)

    def _reject(self, msg: can.Message, rx: float) -> None:
        """An invalid sample frame: not forwarded, but it was transmitted."""
        self.bus.queue(self._frame(msg, rx + OBSERVE_LAG_S))

    def advance(self, now: float) -> None:
        """Decide the model up to now + lag; queue the samples whose end is known."""
        horizon = now + OBSERVE_LAG_S
        while self._next is not None and self._next.t_queue <= horizon:
            self.bus.queue(self._next)
            self.modeled["background"] += 1
            self._next = next(self._bg, None)
        for tr in self.bus.advance(horizon):
            if isinstance(tr.frame.tag, tuple):
                fwd, seq, sent = tr.frame.tag
                due = tr.received
                self.sample_delays.append(due - sent)
                self.queue.append((due, fwd, seq, sent, due - sent))
        for f in self.bus.aborted:
            if isinstance(f.tag, tuple):
                self._drop("tx_timeout")
        self.bus.aborted.clear()

    def pending(self) -> bool:
        """Samples still to deliver or still on the modeled bus."""
        return bool(self.queue) or any(isinstance(f.tag, tuple) for f in self.bus.queued())

    def report(self, busy_span: float) -> dict:
        return {
            "law": "canbus",
            "analysis": self.analysis.as_dict(),
            **(
                {"analyses": {a.frame: a.as_dict() for a in self.law.analyses}} if self.full else {}
            ),
            "modeled_frames": dict(self.modeled),
            "modeled_bus_load": self.bus.busy_s / busy_span if busy_span > 0 else None,
            "bitrate_bit_s": self.timing.bitrate,
            "data_bitrate_bit_s": self.timing.data_bitrate,
            "observe_lag_s": OBSERVE_LAG_S,
            # the analysis bounds the samples queued at instant + base; these came later
            "queued_late_seqs": self.queued_late,
            **({"queued_late_seqs_by_corner": self.queued_late_corner} if self.full else {}),
        }
