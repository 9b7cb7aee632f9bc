"""The sweep file: a grid and random draws that name every run of a campaign.

A sweep file (TOML) looks like campaigns/bump-mc.toml:

    [sweep]
    name = "bump-mc"
    seed = 2026            # master seed: run r draws from SeedSequence(seed, spawn_key=(r,))
    repetitions = 100      # Monte Carlo repetitions of every grid point
    duration_s = 10.0      # s, every run
    step_s = 0.001         # s, every run
    batch_size = 500       # runs per Dask task (one batched simulation)

    [grid]                 # every list must be non-empty; the campaign is their product
    controllers = ["paper", "passive"]          # paper | passive | controller.json
    roads = [{ type = "bump" }, { type = "iso8608", road_class = "C" }]
    speeds_kmh = [30.0]                         # or [random] speed_kmh
    faults = ["paper", "abrupt"]                # fault.parse_fault syntax, or "abrupt"
    delays = [{ law = "uniform" }, { law = "max", tau_m_s = 0.01, tau_M_s = 0.05 }]

    [random]               # per-run draws, uniform in [lo, hi]
    speed_kmh = [20.0, 60.0]       # replaces grid.speeds_kmh (rounded to 0.001 km/h)
    failure_time_s = [1.0, 9.0]    # "abrupt": rho drops from 1 at this time ...
    failure_rho = [0.0, 0.2]       # ... to this value

The runs are quarter cars (the batched simulator, sim/batch.py): a [vehicle]
table is refused.  Every run also draws its own 32-bit seed (delay draws, ISO 8608 phases), so
run r is `can-hil simulate` with that seed: the same file gives the same
runs whatever the number of workers.  Runs are numbered controller-major, so
consecutive run ids share a controller and form the batches.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from can_hil.control import controller as ctl
from can_hil.errors import InputError
from can_hil.model import scenario as scn
from can_hil.model.scenario import Scenario

KEYS = {
    "sweep": {"name", "seed", "repetitions", "duration_s", "step_s", "batch_size"},
    "grid": {"controllers", "roads", "speeds_kmh", "faults", "delays"},
    "random": {"speed_kmh", "failure_time_s", "failure_rho"},
}
DELAY_KEYS = {"law", "tau_m_s", "tau_M_s"}
ROAD_KEYS = {"type", "road_class", "height_m", "length_m", "amplitude_m", "wavelength_m"}


@dataclass(frozen=True)
class SweepSpec:
    name: str
    seed: int
    repetitions: int
    duration_s: float
    step_s: float
    batch_size: int
    controllers: tuple[str, ...]
    roads: tuple[dict, ...]
    speeds_kmh: tuple[float, ...]
    faults: tuple[str, ...]
    delays: tuple[dict, ...]
    random: dict
    source: str
    digest: str  # sha256 of the canonical spec: a resumed campaign must match it

    @property
    def points(self) -> int:
        """Grid points per controller (roads x speeds x faults x delays)."""
        return len(self.roads) * len(self.speeds_kmh) * len(self.faults) * len(self.delays)

    @property
    def n_runs(self) -> int:
        return len(self.controllers) * self.points * self.repetitions

    def batches(self) -> list[tuple[int, int]]:
        """[start, end) run-id ranges: at most batch_size runs, one controller each."""
        per = self.points * self.repetitions
        out = []
        for c in range(len(self.controllers)):
            for a in range(c * per, (c + 1) * per, self.batch_size):
                out.append((a, min(a + self.batch_size, (c + 1) * per)))
        return out

    def run_inputs(self, run_id: int) -> dict[str, Any]:
        """The inputs of run `run_id` (grid point, repetition and its own draws)."""
        if not 0 <= run_id < self.n_runs:
            raise IndexError(run_id)
        ci, ri, si, fi, di, rep = self._index(run_id)
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(run_id,)))
        seed = int(rng.integers(0, 2**32))  # what `can-hil simulate --seed` accepts
        u = rng.random(3)  # always three draws: speed, failure time, failure rho
        speed = self.speeds_kmh[si]
        if "speed_kmh" in self.random:
            lo, hi = self.random["speed_kmh"]
            speed = round(lo + (hi - lo) * float(u[0]), 3)  # km/h, 1 m/h resolution
        fault = self.faults[fi]
        if fault == "abrupt":
            t0, t1 = self.random.get("failure_time_s", (0.25 * self.duration_s,) * 2)
            r0, r1 = self.random.get("failure_rho", (0.0, 0.0))
            fault = f"steps:{t0 + (t1 - t0) * u[1]:.6f}={r0 + (r1 - r0) * u[2]:.6f}"
        road = dict(self.roads[ri])
        delay = self.delays[di]
        return {
            "run_id": run_id,
            "controller": self.controllers[ci],
            "road_type": road.get("type", "bump"),
            "road_class": str(road.get("road_class", "")),
            "speed_kmh": float(speed),
            "fault": fault,
            "delay": delay.get("law", "uniform"),
            "tau_m_s": delay.get("tau_m_s"),
            "tau_M_s": delay.get("tau_M_s"),
            "repetition": rep,
            "seed": seed,
        }

    def _index(self, run_id: int) -> tuple[int, ...]:
        """(controller, road, speed, fault, delay, repetition) indices of a run."""
        rest, rep = divmod(run_id, self.repetitions)
        sizes = (len(self.controllers), len(self.roads), len(self.speeds_kmh), len(self.faults))
        idx = np.unravel_index(rest, (*sizes, len(self.delays)))
        return (*(int(i) for i in idx), rep)

    def scenario(self, inp: dict[str, Any]) -> Scenario:
        """The single-run scenario of a run's inputs (`can-hil simulate` runs the same)."""
        road = dict(self.roads[self._index(inp["run_id"])[1]])
        road["speed_kmh"] = inp["speed_kmh"]
        if road.get("type") == "iso8608":
            road["seed"] = inp["seed"]
        net: dict[str, Any] = {"delay": inp["delay"]}
        for k in ("tau_m_s", "tau_M_s"):
            if inp[k] is not None:
                net[k] = inp[k]
        d = {
            "name": self.name,
            "duration_s": self.duration_s,
            "step_s": self.step_s,
            "seed": inp["seed"],
            "road": road,
            "fault": {"profile": inp["fault"]},
            "network": net,
        }
        return scn.from_dict(d, self.name, self.source)


def _pair(v: Any, what: str) -> tuple[float, float]:
    ok = isinstance(v, list) and len(v) == 2 and all(isinstance(x, int | float) for x in v)
    if not ok or not all(math.isfinite(x) for x in v) or v[0] > v[1]:
        raise InputError(f"{what} must be [lo, hi] with lo <= hi, got {v!r}")
    return float(v[0]), float(v[1])


def _nonempty(d: dict, key: str, default: list | None = None) -> list:
    v = d.get(key, default)
    if not isinstance(v, list) or not v:
        raise InputError(f"[grid] {key} must be a non-empty list")
    return v


def parse(d: dict[str, Any], source: str) -> SweepSpec:
    """Validate a parsed sweep file; every mistake is one InputError line."""
    if "vehicle" in d:  # the runs are built from [grid] alone; none could be a full vehicle
        raise InputError(
            f"{source}: [vehicle] table: the campaign runner is quarter-car only (the batched "
            "simulator, sim/batch.py); run the full vehicle with `can-hil simulate --vehicle "
            "full` or `can-hil report`"
        )
    bad = set(d) - set(KEYS)
    if bad:
        raise InputError(f"{source}: unknown tables {sorted(bad)}: use {sorted(KEYS)}")
    for table, keys in KEYS.items():
        t = d.get(table, {})
        if not isinstance(t, dict):
            raise InputError(f"{source}: [{table}] must be a table")
        bad = set(t) - keys
        if bad:
            raise InputError(f"{source}: unknown keys {sorted(bad)} in [{table}]")
    sw, g, rnd = d.get("sweep", {}), d.get("grid", {}), dict(d.get("random", {}))
    reps = sw.get("repetitions", 1)
    bs = sw.get("batch_size", 500)
    for what, v in (("repetitions", reps), ("batch_size", bs)):
        if not (isinstance(v, int) and v >= 1):
            raise InputError(f"{source}: [sweep] {what} must be an integer >= 1, got {v!r}")
    seed = sw.get("seed", 0)
    if not (isinstance(seed, int) and seed >= 0):
        raise InputError(f"{source}: [sweep] seed must be an integer >= 0, got {seed!r}")
    roads = _nonempty(g, "roads", [{"type": "bump"}])
    for r in roads:
        if not isinstance(r, dict) or set(r) - ROAD_KEYS:
            raise InputError(f"{source}: bad road {r!r}: keys among {sorted(ROAD_KEYS)}")
    delays = _nonempty(g, "delays", [{"law": "uniform"}])
    for dl in delays:
        if not isinstance(dl, dict) or set(dl) - DELAY_KEYS:
            raise InputError(f"{source}: bad delay {dl!r}: keys among {sorted(DELAY_KEYS)}")
    for key in ("speed_kmh", "failure_time_s", "failure_rho"):
        if key in rnd:
            rnd[key] = _pair(rnd[key], f"{source}: [random] {key}")
    speeds = [30.0] if "speed_kmh" in rnd else _nonempty(g, "speeds_kmh", [30.0])
    if "speed_kmh" in rnd and "speeds_kmh" in g:
        raise InputError(f"{source}: give speeds in [grid] speeds_kmh or [random] speed_kmh")
    canon = json.dumps(d, sort_keys=True, default=str)
    spec = SweepSpec(
        name=str(sw.get("name", Path(source).stem)),
        seed=seed,
        repetitions=reps,
        duration_s=float(sw.get("duration_s", 10.0)),
        step_s=float(sw.get("step_s", 0.001)),
        batch_size=bs,
        controllers=tuple(str(c) for c in _nonempty(g, "controllers", ["paper"])),
        roads=tuple(roads),
        speeds_kmh=tuple(float(v) for v in speeds),
        faults=tuple(str(f) for f in _nonempty(g, "faults", ["paper"])),
        delays=tuple(delays),
        random=rnd,
        source=source,
        digest=hashlib.sha256(canon.encode()).hexdigest(),
    )
    validate(spec)
    return spec


def validate(spec: SweepSpec) -> None:
    """Build one scenario per grid combination now, so no run fails mid-campaign."""
    from can_hil.control.delay import grid_bounds
    from can_hil.control.network import network_bounds

    ctrls = load_controllers(spec)
    for point in range(spec.points):
        sc = spec.scenario(spec.run_inputs(point * spec.repetitions))
        for c in ctrls.values():
            if c is not None:
                _, lo, hi = network_bounds(sc, c)
                ctl.check_network(c.network.h, lo, hi)
                grid_bounds(lo, hi, sc.step_s)


def load_controllers(spec: SweepSpec) -> dict[str, ctl.Controller | None]:
    """Every controller of the grid, loaded once (the driver ships them to the workers)."""
    base = Path(spec.source).parent
    out: dict[str, ctl.Controller | None] = {}
    for name in spec.controllers:
        p = base / name  # a path as given, else relative to the sweep file
        use = name if name in ctl.BUILTINS or Path(name).is_file() or not p.is_file() else str(p)
        out[name] = ctl.load(use)
    return out


def load(path: str) -> SweepSpec:
    p = Path(path)
    if not p.is_file():
        raise InputError(f"sweep file {path!r} not found")
    try:
        d = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{p}: invalid TOML ({exc})") from None
    return parse(d, str(p))
