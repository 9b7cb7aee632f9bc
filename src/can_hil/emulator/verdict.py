"""Did an emulated run keep real time?  Its nodes' timing records against a budget.

Every node of `can-hil run` logs its own timing (emulator/realtime.py save_timing,
out/timing-<role>-<pid>.npz): the lateness of each step start against its due time
on CLOCK_MONOTONIC and the thread CPU time of each step's work.  The rig, the
actuator ECU(s) and the sensor ECU(s) run fixed steps and are judged on them; the
bus shaper sends at due times rather than in steps, so its sends are reported and
it is judged on what it delivered: the bus log's delays against [tau_m, tau_M],
where a late delivery is excused only when the stall monitor witnessed the host
stalling through it (delivery.delivery_check).

A run outside its budget measured something else than the closed loop it set out
to emulate (a controller that ran its steps late applied late forces), so its
ride numbers are not results: the summary sets them aside under RIDE_NOT_VALID.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from can_hil.errors import InputError

KEPT, NOT_KEPT = "real-time kept", "not in real time"
# `can-hil run --clock virtual`: every node waits for the others, so no step is late and
# the ride numbers hold on any host; the bus checks still judge the run
VIRTUAL = "virtual time (lock-step): real time not at stake"
EXIT_NOT_REAL_TIME = 3  # `can-hil run`: the run ended, but not in real time
JUDGED = ("rig", "actuator", "sensor")  # fixed-step nodes; each must leave a record
RIDE_NOT_VALID = "ride_not_valid"
# summary.json keys that are ride numbers (or their comparison with offline and passive)
RIDE_KEYS = (
    "rms_accel_mps2",
    "peak_accel_mps2",
    "aw_rms_mps2",
    "crest_factor",
    "mtvv_mps2",
    "vdv_mps175",
    "mtvv_aw_ratio",
    "vdv_aw_ratio",
    "max_suspension_deflection_m",
    "deflection_within_zmax",
    "max_normalized_tyre_load",
    "max_actuator_force_n",
    "rms_actuator_force_n",
    "offline_rms_accel_mps2",
    "passive_rms_accel_mps2",
    "rms_vs_offline_percent",
    "replay",
    "rms_vs_replay_percent",
    "heave_rms_mps2",
    "heave_max_mps2",
    "pitch_rms_radps2",
    "pitch_max_radps2",
    "roll_rms_radps2",
    "roll_max_radps2",
    "corners",
    "offline",
    "passive_heave_rms_mps2",
    "passive_pitch_rms_radps2",
)
STALL_ENV = "CAN_HIL_TEST_STALL"


@dataclass(frozen=True)
class Budget:
    """What a run may miss and still count as run in real time.

    miss_ms: a step start later than this (ms) is a deadline miss; miss_percent: at
    most this share (%) of each judged node's steps may miss; hard_ms: no step start
    later than this (ms); unexplained: deliveries outside [tau_m, tau_M] that no
    witnessed host stall explains (count, over the whole run)."""

    miss_ms: float = 1.0
    miss_percent: float = 0.1
    hard_ms: float = 5.0
    unexplained: int = 0

    @classmethod
    def parse(cls, spec: str) -> Budget:
        """`miss_ms=1,miss_percent=0.1,hard_ms=5,unexplained=0` (any subset)."""
        names = {f.name: f.type for f in fields(cls)}
        kw: dict[str, Any] = {}
        for part in filter(None, (p.strip() for p in spec.split(","))):
            key, eq, val = part.partition("=")
            key = key.strip()
            if not eq or key not in names:
                raise InputError(
                    f"bad --rt-budget item {part!r}: use {', '.join(f'{k}=N' for k in names)}"
                )
            try:
                v = int(val) if key == "unexplained" else float(val)
            except ValueError:
                raise InputError(f"--rt-budget {key}: not a number: {val!r}") from None
            if not (math.isfinite(v) and v >= 0):
                raise InputError(f"--rt-budget {key}: needs a finite number >= 0, not {val!r}")
            kw[key] = v
        b = cls(**kw)
        if b.hard_ms < b.miss_ms:
            raise InputError(f"--rt-budget: hard_ms {b.hard_ms} is below miss_ms {b.miss_ms}")
        if b.miss_percent > 100:
            raise InputError(f"--rt-budget: miss_percent {b.miss_percent} is over 100")
        return b

    def allowed(self, steps: int) -> int:
        """Deadline misses allowed in `steps` steps."""
        return math.floor(self.miss_percent / 100 * steps + 1e-9)

    def describe(self) -> str:
        return (
            f"at most {self.miss_percent:g} % of each node's step starts more than "
            f"{self.miss_ms:g} ms late, none more than {self.hard_ms:g} ms; at most "
            f"{self.unexplained} deliveries outside [tau_m, tau_M] no host stall explains"
        )


@dataclass
class NodeTiming:
    """One node process's timing record (realtime.save_timing)."""

    role: str
    pid: int
    what: str  # "step start" (fixed-step loops) or "send" (the shaper)
    period_s: float  # the node's step (NaN: none)
    late_s: np.ndarray  # lateness of each step start (or send), s
    cpu_s: np.ndarray  # thread CPU time of each step's work, s (NaN: not measured)

    @property
    def judged(self) -> bool:
        return self.role.partition("-")[0] in JUDGED


_NAME = re.compile(r"timing-(?P<role>.+)-(?P<pid>\d+)\.npz")


def load(out: Path) -> list[NodeTiming]:
    """Every timing record in a run folder, by role then pid."""
    nodes = []
    for p in sorted(out.glob("timing-*.npz")):
        m = _NAME.fullmatch(p.name)
        if m is None:  # e.g. a temporary file of a node killed while it wrote
            continue
        with np.load(p) as z:
            nodes.append(
                NodeTiming(
                    role=str(z["role"]),
                    pid=int(m["pid"]),
                    what=str(z["what"]),
                    period_s=float(z["period_s"]),
                    late_s=np.asarray(z["late_s"], dtype=float),
                    cpu_s=np.asarray(z["cpu_s"], dtype=float),
                )
            )
    return sorted(nodes, key=lambda n: (n.role, n.pid))


def figures(n: NodeTiming, b: Budget) -> dict[str, Any]:
    """One node's figures: steps, misses over the budget's limits, lateness (ms), CPU
    time per step (us)."""
    lat, cpu = n.late_s, n.cpu_s[np.isfinite(n.cpu_s)]
    d: dict[str, Any] = {
        "what": n.what,
        "judged": n.judged,
        "period_ms": None if not math.isfinite(n.period_s) else n.period_s * 1e3,
        "steps": int(lat.size),
        "late_over_miss_ms": int(np.sum(lat > b.miss_ms * 1e-3)),
        "allowed_misses": b.allowed(int(lat.size)),
        "late_over_hard_ms": int(np.sum(lat > b.hard_ms * 1e-3)),
    }
    if lat.size:
        d.update(
            late_median_ms=float(np.median(lat) * 1e3),
            late_p99_ms=float(np.percentile(lat, 99) * 1e3),
            late_max_ms=float(lat.max() * 1e3),
        )
    if cpu.size:
        d.update(
            cpu_median_us=float(np.median(cpu) * 1e6),
            cpu_p99_us=float(np.percentile(cpu, 99) * 1e6),
            cpu_max_us=float(cpu.max() * 1e6),
        )
    return d


def unexplained(checks: dict[str, Any]) -> int:
    """Deliveries outside [tau_m, tau_M] no witnessed stall explains (all of them when no
    stall record exists)."""
    n = checks.get("delays_out_of_bounds_unexplained", checks.get("delays_out_of_bounds", 0))
    return int(n)


def judge(
    nodes: list[NodeTiming],
    bus_checks: dict[str, dict[str, Any]],
    budget: Budget | None = None,
    host_stalls: dict[str, Any] | None = None,
    clock: str = "real-time",
) -> dict[str, Any]:
    """The verdict on a run: `verdict` (KEPT or NOT_KEPT), `kept`, `reasons` (one
    sentence each: which node, how many misses, the worst lateness), the budget, each
    node's figures, the unexplained deliveries per bus_checks entry (the quarter car's
    "bus", or each corner).  With clock "virtual" the nodes' lateness is not judged
    (virtual time waits for every node; their CPU figures are still reported), the
    records and the bus checks are: `verdict` is then VIRTUAL when they hold."""
    virtual = clock == "virtual"
    b = budget or Budget()
    counts: dict[str, int] = {}
    for n in nodes:
        counts[n.role] = counts.get(n.role, 0) + 1
    per: dict[str, dict[str, Any]] = {}
    reasons: list[str] = []
    for n in nodes:
        label = n.role if counts[n.role] == 1 else f"{n.role} (pid {n.pid})"
        f = per[label] = figures(n, b)
        if not n.judged or virtual:
            continue
        late = f["late_over_miss_ms"] > f["allowed_misses"]
        hard = f["late_over_hard_ms"] > 0
        if not (late or hard):
            continue
        what = f"{n.what}s" if n.what != "step start" else "step starts"
        r = (
            f"{label}: {f['late_over_miss_ms']} of {f['steps']} {what} more than "
            f"{b.miss_ms:g} ms late (budget {f['allowed_misses']}), {f['late_over_hard_ms']} "
            f"more than {b.hard_ms:g} ms (budget 0), worst {f['late_max_ms']:.1f} ms"
        )
        if "cpu_median_us" in f and f["period_ms"] is not None:
            r += (
                f"; CPU per step median {f['cpu_median_us']:.0f} us, p99 "
                f"{f['cpu_p99_us']:.0f} us of its {f['period_ms'] * 1e3:.0f} us period"
            )
        reasons.append(r)
    for role in JUDGED:
        if not any(n.role.partition("-")[0] == role for n in nodes):
            reasons.append(f"{role}: no timing record (timing-{role}*-<pid>.npz)")
    bad = {k: unexplained(c) for k, c in bus_checks.items()}
    if sum(bad.values()) > b.unexplained:
        where = ", ".join(f"{k} {v}" for k, v in bad.items() if v)
        reasons.append(
            f"bus: {sum(bad.values())} deliveries outside [tau_m, tau_M] that no witnessed "
            f"host stall explains ({where}; budget {b.unexplained})"
        )
    kept = not reasons
    return {
        "verdict": (VIRTUAL if virtual else KEPT) if kept else NOT_KEPT,
        "clock": clock,
        "kept": kept,
        "reasons": reasons,
        "budget": asdict(b),
        "nodes": per,
        "deliveries_out_of_bounds_unexplained": bad,
        "host_stalls": host_stalls,
        "source": "timing-<role>-<pid>.npz (each node's step lateness on CLOCK_MONOTONIC "
        "and thread CPU time per step) and the bus checks of the bus log",
    }


def set_aside(d: dict[str, Any], verdict: dict[str, Any]) -> None:
    """A run outside its budget: its ride numbers move under RIDE_NOT_VALID (in place)."""
    if verdict["kept"]:
        return
    moved = {k: d.pop(k) for k in RIDE_KEYS if k in d}
    d[RIDE_NOT_VALID] = {
        "why": "the run did not keep real time (realtime.reasons): these ride numbers "
        "and their comparison with offline are not results",
        **moved,
    }


def headline(v: dict[str, Any]) -> list[str]:
    """The verdict as the first line(s) of a printed summary."""
    b = Budget(**v["budget"])
    if v["kept"] and v.get("clock") == "virtual":
        return [f"verdict: {VIRTUAL} (bus checks held; no node's lateness judged)"]
    if v["kept"]:
        return [f"verdict: {KEPT} (budget: {b.describe()})"]
    return [
        f"verdict: {NOT_KEPT}: the ride numbers of this run are not valid (budget: {b.describe()})",
        *(f"  - {r}" for r in v["reasons"]),
    ]


def timing_lines(v: dict[str, Any]) -> list[str]:
    """Each node's timing figures, one line per node."""
    b = v["budget"]
    lines = [
        "  timing per node (timing-*.npz: lateness of step starts, or of the shaper's sends, "
        "on CLOCK_MONOTONIC; CPU: thread time per step)",
        f"    {'node':<18} {'period':>8} {'steps':>6} {'>' + format(b['miss_ms'], 'g') + ' ms':>7} "
        f"{'>' + format(b['hard_ms'], 'g') + ' ms':>8} {'late p99 / max ms':>18} "
        f"{'CPU median / p99 / max us':>26}",
    ]
    nan = float("nan")
    for label, f in v["nodes"].items():
        per = "-" if f["period_ms"] is None else f"{f['period_ms']:g} ms"
        tag = "" if f["judged"] else " (sends; judged by delivery)"
        lines.append(
            f"    {label:<18} {per:>8} {f['steps']:>6} {f['late_over_miss_ms']:>7} "
            f"{f['late_over_hard_ms']:>8} "
            f"{f.get('late_p99_ms', nan):>8.2f} / {f.get('late_max_ms', nan):>7.2f} "
            f"{f.get('cpu_median_us', nan):>8.0f} / {f.get('cpu_p99_us', nan):>6.0f} / "
            f"{f.get('cpu_max_us', nan):>6.0f}{tag}"
        )
    hs = v.get("host_stalls")
    if hs:
        lines.append(
            f"  host stalls ({hs.get('source', 'stall monitor')}) {hs['count']} over 1 ms, "
            f"{hs['total_s'] * 1e3:.1f} ms in all, longest {hs['max_s'] * 1e3:.1f} ms"
        )
    return lines


def not_valid_line() -> str:
    return (
        f"  ride numbers: not valid (the run did not keep real time); set aside in "
        f"summary.json under {RIDE_NOT_VALID!r}, not compared with offline"
    )


def stalls_from_env(duration_s: float) -> list[tuple[str, float, float]]:
    """CAN_HIL_TEST_STALL=role@T:MS[,role@T:MS...]: stop that node's process for MS ms
    at scene time T s (SIGSTOP, then SIGCONT): a deliberate deadline miss, to test that
    the run says so.  [] when unset."""
    spec = os.environ.get(STALL_ENV, "").strip()
    out = []
    for part in filter(None, (p.strip() for p in spec.split(","))):
        role, _, rest = part.partition("@")
        at, _, ms = rest.partition(":")
        try:
            t, dur = float(at), float(ms)
        except ValueError:
            raise InputError(f"bad {STALL_ENV} item {part!r}: use role@T:MS") from None
        if not role or not (0 < t < duration_s) or not (0 < dur < 10_000):
            raise InputError(
                f"bad {STALL_ENV} item {part!r}: needs a role, 0 s < T < {duration_s:g} s, "
                "0 < MS < 10000"
            )
        out.append((role, t, dur))
    return out
