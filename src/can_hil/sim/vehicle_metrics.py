"""Metrics of a full-vehicle run: the quarter-car keys plus body and per-corner keys.

The keys `can-hil simulate --json` prints for a quarter car keep their meaning
where one exists: the vertical acceleration is the body's at the CG (heave),
packets are summed over the four corners, deflection, tyre load and force are
the worst corner.  Added: heave, pitch and roll acceleration RMS and max, and
per corner (FL, FR, RL, RR) deflection, tyre load normalized as the quarter
car's (kt (zu - zr) / F0, F0 the corner's static tyre load), the smallest tyre
force and the time spent lifted off, commanded and applied force, packets.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from can_hil.model.plant import ZMAX
from can_hil.model.scenario import Scenario
from can_hil.model.vehicle import CORNERS, corner_seeds
from can_hil.model.vehicle_setup import format_params
from can_hil.sim.metrics import rms, transmission_rate
from can_hil.sim.vehicle import VehicleResult
from can_hil.sim.wk import format_iso2631


def vehicle_summary(sc: Scenario, res: VehicleResult, seeds: list[int] | None = None):
    """The JSON object of one full-vehicle run (SI units in every key name)."""
    from can_hil.sim.wk import iso2631

    dt = float(res.t[1] - res.t[0]) if res.t.size > 1 else sc.step_s
    heave, pitch, roll = res.acc.T
    sampled, sent = int(res.sampled.sum()), int(res.transmitted.sum())
    max_defl = float(np.max(np.abs(res.deflection)))
    seeds = corner_seeds(sc.seed) if seeds is None else seeds
    d: dict[str, Any] = {
        "controller": res.controller_name,
        "rms_accel_mps2": rms(heave),
        "peak_accel_mps2": float(np.max(np.abs(heave))),
        "sampled": sampled,
        "transmitted": sent,
        "transmission_rate": transmission_rate(sent, sampled),
        "max_suspension_deflection_m": max_defl,
        "deflection_within_zmax": bool(max_defl < ZMAX),
        "max_normalized_tyre_load": float(np.max(np.abs(res.tyre_load))),
        "max_actuator_force_n": float(np.max(np.abs(res.uf))),
        "rms_actuator_force_n": rms(res.uf),
        **iso2631(heave, dt),  # a_w and ISO 2631-1 6.3 (crest factor, MTVV, VDV) of heave
        "heave_rms_mps2": rms(heave),
        "heave_max_mps2": float(np.max(np.abs(heave))),
        "pitch_rms_radps2": rms(pitch),
        "pitch_max_radps2": float(np.max(np.abs(pitch))),
        "roll_rms_radps2": rms(roll),
        "roll_max_radps2": float(np.max(np.abs(roll))),
        "corners": {},
    }
    for j, c in enumerate(CORNERS):
        lifted = res.tyre_force[:, j] <= 0.0
        d["corners"][c] = {
            "rms_accel_mps2": rms(res.corner_acc[:, j]),
            "max_suspension_deflection_m": float(np.max(np.abs(res.deflection[:, j]))),
            "max_normalized_tyre_load": float(np.max(np.abs(res.tyre_load[:, j]))),
            "min_tyre_force_n": float(np.min(res.tyre_force[:, j])),
            "liftoff_s": float(lifted.sum() * dt),
            "max_commanded_force_n": float(np.max(np.abs(res.u[:, j]))),
            "rms_commanded_force_n": rms(res.u[:, j]),
            "max_applied_force_n": float(np.max(np.abs(res.uf[:, j]))),
            "rms_applied_force_n": rms(res.uf[:, j]),
            "sampled": int(res.sampled[j]),
            "transmitted": int(res.transmitted[j]),
            "transmission_rate": transmission_rate(int(res.transmitted[j]), int(res.sampled[j])),
            "delay_seed": int(seeds[j]),
        }
    d.update(sc.provenance())
    if sc.vehicle is not None:
        d.update(sc.vehicle.describe())
    if res.network is not None:
        d["network"] = network_summary(res.network)
    return d


def delay_stats(delays_s: np.ndarray, tau_m: float, tau_M: float) -> dict[str, Any]:
    """min / median / p99 / max (s) of a corner's delays and how many lie outside
    [tau_m, tau_M] (s)."""
    x = np.asarray(delays_s, dtype=float)
    if x.size == 0:
        return {"samples": 0}
    return {
        "samples": int(x.size),
        "delay_min_s": float(x.min()),
        "delay_median_s": float(np.median(x)),
        "delay_p99_s": float(np.percentile(x, 99)),
        "delay_max_s": float(x.max()),
        "delays_out_of_bounds": int(np.sum((x < tau_m) | (x > tau_M))),
        "tau_m_s": tau_m,
        "tau_M_s": tau_M,
    }


def network_summary(net: dict[str, Any]) -> dict[str, Any]:
    """The `network` key of a run on the CAN bus model: per corner the delay distribution
    against [tau_m, tau_M] beside the analysed bound, and the bus load per frame."""
    corners = {}
    for c in CORNERS:
        a = net["analysis"][c]
        corners[c] = {
            "frame": a["frame"],
            "can_id": a["can_id"],
            **delay_stats(net["delays"][c][:, 1], net["tau_m_s"], net["tau_M_s"]),
            "analysed_best_s": a["best_delay_s"],
            "analysed_worst_s": a["worst_delay_s"],
            "worst_case_response_s": a["worst_case_response_s"],
        }
    a0 = net["analysis"][CORNERS[0]]
    return {
        "law": "canbus",
        "corners": corners,
        "base_latency_s": a0["base_latency_s"],
        "background_load": a0["background_load"],
        "background_messages": a0["background_messages"],
        "bus_load": net["bus_load"],
        "analysis_source": a0["source"],
    }


def format_delays(corners: dict[str, Any], label: str = "delay") -> list[tuple[str, str]]:
    """One row per corner: min / median / p99 / max (ms) against [tau_m, tau_M] and the
    analysed worst case."""
    rows = []
    for c, v in corners.items():
        if not v.get("samples"):
            rows.append((f"{c} {label}", "no samples"))
            continue
        rows.append(
            (
                f"{c} {label}",
                f"{v['frame']} {v['can_id']:#05x}: {v['samples']} samples, min / median / p99 "
                f"/ max {1e3 * v['delay_min_s']:.3f} / {1e3 * v['delay_median_s']:.3f} / "
                f"{1e3 * v['delay_p99_s']:.3f} / {1e3 * v['delay_max_s']:.3f} ms in "
                f"[{1e3 * v['tau_m_s']:g}, {1e3 * v['tau_M_s']:g}] ms "
                f"({v['delays_out_of_bounds']} outside); analysed worst "
                f"{1e3 * v['analysed_worst_s']:.3f} ms",
            )
        )
    return rows


def format_bus_load(load: dict[str, Any]) -> str:
    per = load.get("bus_load_percent", {})
    rate = load.get("bitrate_bit_s", 500e3) / 1e3
    total = load.get("total_bus_load_percent", 0)
    return f"{total:.2f} % of {rate:g} kbit/s: " + ", ".join(
        f"{k} {v:.2f} %" for k, v in per.items()
    )


def format_vehicle(d: dict[str, Any]) -> str:
    """The text form of vehicle_summary(): every number with its unit."""
    tr = d["transmission_rate"]

    def pair(key: str, unit: tuple[str, str]) -> str:
        return f"{d[key + '_rms_' + unit[0]]:.4f} / {d[key + '_max_' + unit[0]]:.4f} {unit[1]}"

    lin, ang = ("mps2", "m/s^2"), ("radps2", "rad/s^2")
    rows = [
        ("heave (CG) accel RMS / max", pair("heave", lin)),
        ("pitch accel RMS / max", pair("pitch", ang)),
        ("roll accel RMS / max", pair("roll", ang)),
        ("Wk-weighted heave a_w", f"{d['aw_rms_mps2']:.4f} m/s^2 (ISO 2631-1)"),
        ("heave ISO 2631-1 6.3", format_iso2631(d)),
        (
            "packets (4 corners)",
            f"{d['transmitted']} transmitted / {d['sampled']} sampled"
            + ("" if tr is None else f" (TR {100 * tr:.1f} %)"),
        ),
    ]
    for c, v in d["corners"].items():
        rows.append(
            (
                f"{c}",
                f"defl {v['max_suspension_deflection_m'] * 1e3:.2f} mm, tyre load "
                f"{v['max_normalized_tyre_load']:.3f}, "
                f"min tyre force {v['min_tyre_force_n']:.0f} N "
                f"(lift-off {v['liftoff_s']:.3f} s), force cmd/applied max "
                f"{v['max_commanded_force_n']:.0f}/{v['max_applied_force_n']:.0f} N, packets "
                f"{v['transmitted']}/{v['sampled']} (delay seed {v['delay_seed']})",
            )
        )
    net = d.get("network")
    if net is not None:
        rows += format_delays(net["corners"])
        rows.append(("bus load (model)", format_bus_load(net["bus_load"])))
    head = (
        f"controller {d['controller']} | full vehicle ({format_params(d)}, "
        f"tracks {d.get('tracks', 'both')}) | {d['road']} | fault {d['fault']} | "
        f"{d['duration_s']} s | seed {d['seed']} | scenario {d['scenario']} "
        f"({d['scenario_source']})"
    )
    w = max(len(k) for k, _ in rows)
    return "\n".join([head] + [f"  {k:<{w}}  {v}" for k, v in rows])
