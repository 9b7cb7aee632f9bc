"""The comfort results tables (docs/results.md, "Controllers that ride better").

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/ride_table.py [--no-cert] [--json F]

Bump: built-in `bump` (30 km/h, paper fault profile, uniform delays [10, 50] ms, 10 s =
500 samples), delay seeds 0..9.  Random roads: ISO 8608 class A 40 km/h and class C
80 km/h (scenarios/random-class-a-40kmh.toml with the road replaced; road and delay seed
0..4, 10 s).  "%" = relative to passive on the same seed (negative = better); "worst" =
the least improvement over the seeds.  a_w: ISO 2631-1 Wk-weighted RMS (sim/wk.py).
Certificate: design.certify.certificate, Wirtinger, rho grid 5 + dense re-check 201 (the sampled
certificate of comfort-sampled-r4 is in its file: `can-hil analyze FILE --method sampled`).
Physical limit: design/synthesis/ridelimit.py (ideal prediction over 70 ms data age, full-state
Wk-LQR, |uf| <= 3000 N), road seeds 0..2.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from can_hil.control.controller import load
from can_hil.model.road import ISO8608Road
from can_hil.model.scenario import load as load_scenario
from can_hil.sim.simulate import simulate
from can_hil.sim.wk import aw_rms

ROOT = Path(__file__).resolve().parents[1]
CONTROLLERS = [
    ("paper", "paper"),
    ("ft-paper-example", str(ROOT / "controllers/ft-paper-example.json")),
    ("shared-output", str(ROOT / "controllers/shared-output.json")),
    ("comfort (= comfort-slow, Wirtinger-certified)", "comfort"),
    ("comfort-certified", str(ROOT / "controllers/comfort-certified.json")),
    ("comfort-slow-k10r2", str(ROOT / "controllers/comfort-slow-k10r2.json")),
    ("comfort-slow-r3-tt (time-triggered)", str(ROOT / "controllers/comfort-slow-r3-tt.json")),
    ("comfort-ride (best uncertified)", str(ROOT / "controllers/comfort-ride.json")),
    (
        "comfort-sampled-r4 (r / 4, r_a / 2, eps 0.375; sampled certificate)",
        str(ROOT / "controllers/comfort-sampled-r4.json"),
    ),
]
BUMP_SEEDS = range(10)
ROAD_SEEDS = range(5)


_PROFILES: dict = {}


@dataclass(frozen=True)
class MemoRoad(ISO8608Road):
    """The same ISO 8608 road, keeping every profile it synthesized: each controller of
    the table drives the same roads, and the 400-wave synthesis is most of a run's time.
    The values are those of ISO8608Road (the same call, made once)."""

    def _chunks(self, t: np.ndarray, which: str) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        key = (self, which, t.shape, t.tobytes())
        if key not in _PROFILES:
            _PROFILES[key] = super()._chunks(t, which)
        return _PROFILES[key].copy()


def road(cls: str, kmh: float, seed: int):  # noqa: ANN201
    sc = load_scenario(str(ROOT / "scenarios/random-class-a-40kmh.toml"))
    return replace(sc, name=f"iso8608-{cls}-{kmh:g}kmh", seed=seed,
                   road=MemoRoad(road_class=cls, speed_kmh=kmh, seed=seed))  # fmt: skip


def measure(ctrl, scs, key):  # noqa: ANN001, ANN201
    out = []
    for sc in scs:
        r = simulate(sc, ctrl)
        a = float(np.sqrt(np.mean(r.accel**2))) if key == "rms" else aw_rms(r.accel, sc.step_s)
        out.append({"v": a, "tx": r.transmitted, "uf": float(np.abs(r.uf).max()),
                    "defl": float(np.abs(r.deflection).max()),
                    "tyre": float(np.abs(r.tyre_load).max())})  # fmt: skip
    return out


def rel(rows, pas):  # noqa: ANN001, ANN201
    p = [100 * (r["v"] / q["v"] - 1) for r, q in zip(rows, pas, strict=True)]
    return float(np.mean(p)), float(max(p))


def scenarios():  # noqa: ANN201
    """The bump delay seeds and the two random roads' seeds, as measured below."""
    bump = [replace(load_scenario("bump"), seed=s) for s in BUMP_SEEDS]
    roads = {k: [road(c, v, s) for s in ROAD_SEEDS] for k, c, v in (("A40", "A", 40.0),
                                                                   ("C80", "C", 80.0))}  # fmt: skip
    return bump, roads


def passive_runs(bump, roads):  # noqa: ANN001, ANN201
    """Passive on every scenario: the reference of every "%"."""
    pas = {"bump": measure(None, bump, "rms")}
    pas.update({k: measure(None, v, "aw") for k, v in roads.items()})
    return pas


def controller_figures(c, bump, roads, pas):  # noqa: ANN001, ANN201
    """One controller's row (without the certificate): bump RMS mean, % mean (worst),
    packets max, the worst force, deflection and tyre loads, a_w % on A40 and C80."""
    pb = pas["bump"]
    b = measure(c, bump, "rms")
    ra = {k: measure(c, v, "aw") for k, v in roads.items()}
    allr = b + ra["A40"] + ra["C80"]
    m, w = rel(b, pb)
    return {
        "bump_rms": float(np.mean([r["v"] for r in b])), "bump_pct": m, "bump_worst": w,
        "packets_max": max(r["tx"] for r in b), "max_uf": max(r["uf"] for r in allr),
        "max_defl_mm": 1e3 * max(r["defl"] for r in allr),
        "max_tyre_bump": max(r["tyre"] for r in b),
        "A40": rel(ra["A40"], pas["A40"]), "C80": rel(ra["C80"], pas["C80"]),
        "C80_tyre": max(r["tyre"] for r in ra["C80"]),
        "A40_packets": float(np.mean([r["tx"] for r in ra["A40"]])),
    }  # fmt: skip


#: the physical limit's rows: (label, ISO 8608 class, km/h, force weight r 1/N^2)
LIMIT_ROWS = (("A40", "A", 40.0, 1e-8), ("C80", "C", 80.0, 1e-6), ("C80", "C", 80.0, 1e-7))


def physical_limit(rows=LIMIT_ROWS):  # noqa: ANN001, ANN201
    """design/synthesis/ridelimit.py on road seeds 0-2: H2 formula % and time-domain % (mean) of
    a_w vs passive, the worst |uf| (N), deflection (mm) and tyre load."""
    from can_hil.design.synthesis import ridelimit as L

    lim = []
    for k, cls, v, rr in rows:
        K = L.gain(0.0, 0.0, rr)
        h2 = 100 * L.variances(K, 0.07)[0]
        td, tp = [], []
        for s in range(3):
            sc = road(cls, v, s)
            td.append(L.time_domain(K, 0.07, sc))
            tp.append(L.passive_td(sc))
        pp = [100 * (t["aw"] / q["aw"] - 1) for t, q in zip(td, tp, strict=True)]
        lim.append({"road": k, "r": rr, "h2_pct": h2, "td_pct": float(np.mean(pp)),
                    "max_uf": max(t["max_uf"] for t in td),
                    "max_defl_mm": 1e3 * max(t["max_defl"] for t in td),
                    "max_tyre": max(t["max_tyre"] for t in td)})  # fmt: skip
    return lim


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--no-cert", action="store_true")
    ap.add_argument("--no-limit", action="store_true")
    ap.add_argument("--json")
    ap.add_argument("--only", action="append", help="rows whose label starts with this")
    a = ap.parse_args()
    bump, roads = scenarios()
    pas = passive_runs(bump, roads)
    res = {}
    print(
        "| controller | bump RMS m/s^2 (mean of 10) | % below passive mean (worst) | packets "
        "of 500 (max) | max abs(uf) N | max deflection mm | max tyre load | A40 a_w % mean "
        "(worst) | C80 a_w % mean (worst) | C80 max tyre | certified scope | gamma |"
    )
    print("| --- " * 12 + "|")
    pb = pas["bump"]
    print(f"| passive | {np.mean([r['v'] for r in pb]):.4f} | 0 | 0 | 0 | "
          f"{1e3 * max(r['defl'] for r in pb):.1f} | {max(r['tyre'] for r in pb):.3f} | 0 | 0 | "
          f"{max(r['tyre'] for r in pas['C80']):.3f} | - | - |")  # fmt: skip
    for label, spec in CONTROLLERS:
        if a.only and not any(label.startswith(o) for o in a.only):
            continue
        if spec.endswith(".json") and not Path(spec).exists():
            print(f"| {label} | (missing {spec}) |", file=sys.stderr)
            continue
        c = load(spec)
        d = controller_figures(c, bump, roads, pas)
        scope, gam = "-", None
        if not a.no_cert:
            from can_hil.design.certify.certificate import certify

            cr = certify(c, rho_grid=5)
            scope = (
                cr.scope
                if cr.certified
                else ("refused: " if not cr.stable else "no: ") + (cr.message[:60])
            )
            gam = cr.gamma if cr.certified else None
        m, w = d["bump_pct"], d["bump_worst"]
        d.update({"scope": scope, "gamma": gam})
        res[label] = d
        g = "-" if gam is None else f"{gam:.2f}"
        print(f"| {label} | {d['bump_rms']:.4f} | {m:.1f} ({w:.1f}) | {d['packets_max']} | "
              f"{d['max_uf']:.0f} | {d['max_defl_mm']:.1f} | {d['max_tyre_bump']:.3f} | "
              f"{d['A40'][0]:.1f} ({d['A40'][1]:.1f}) | {d['C80'][0]:.1f} ({d['C80'][1]:.1f}) | "
              f"{d['C80_tyre']:.3f} | {scope} | {g} |", flush=True)  # fmt: skip
    if not a.no_limit:
        print("\nphysical limit (ideal prediction over 70 ms, full-state Wk-LQR, |uf| <= 3000 N "
              "saturated, road seeds 0-2):")  # fmt: skip
        print(
            "| road | r 1/N^2 | H2 formula % | time domain % (mean of 3) | max abs(uf) N | "
            "max deflection mm | max tyre |"
        )
        print("| --- " * 7 + "|")
        lim = physical_limit()
        for row in lim:
            print(f"| {row['road']} | {row['r']:g} | {row['h2_pct']:.1f} | {row['td_pct']:.1f} | "
                  f"{row['max_uf']:.0f} | {row['max_defl_mm']:.1f} | {row['max_tyre']:.3f} |",
                  flush=True)  # fmt: skip
        res["limit"] = lim  # type: ignore[assignment]
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
