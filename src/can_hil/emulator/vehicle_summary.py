"""summary.json of an emulated full-vehicle run, beside the offline full-car simulator.

The keys are those of `can-hil simulate --vehicle full --json` (sim/vehicle_metrics.py),
computed from the rig's series (rig.npz) and, for packets, the bus log; added: the bus
checks per corner (delivery.delivery_check on each corner's frames), the bus load per
frame, whether each corner's released frames are exactly its own sensor ECU's
releases, and the same scenario and seeds through the offline simulator
(`rms_vs_offline_percent`: heave and pitch RMS, emulated against offline, %), and
`realtime`, the verdict on the run's timing (emulator/verdict.py): outside its budget
the ride numbers are set aside under verdict.RIDE_NOT_VALID.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from can_hil.can import buslog
from can_hil.control.controller import Controller
from can_hil.emulator import delivery, outcome, stallmon, verdict
from can_hil.model.scenario import Scenario
from can_hil.model.vehicle import CORNERS, corner_seeds
from can_hil.sim.metrics import rms
from can_hil.sim.vehicle import VehicleResult, simulate_vehicle
from can_hil.sim.vehicle_metrics import (
    delay_stats,
    format_bus_load,
    format_delays,
    vehicle_summary,
)


def _pct(a: float, b: float) -> float:
    return 100.0 * (a / b - 1.0)


def summarize_vehicle(
    sc: Scenario,
    ctrl: Controller,
    out: Path,
    *,
    law: str = "numpy",
    bus_desc: str = "",
    wall_s: float | None = None,
    budget: verdict.Budget | None = None,
    clock: str = "real-time",
) -> dict[str, Any]:
    from can_hil.control.network import network_bounds

    assert sc.vehicle is not None
    rig = dict(np.load(out / "rig.npz"))
    log = buslog.read(out / "bus.log")
    h, tau_m, tau_M = network_bounds(sc, ctrl)
    stalls = stallmon.load(out)
    # virtual time has no host stalls: the shaper's record is a real-time witness only
    real = clock != "virtual"
    if stalls is None and real and log.t0 is not None and (out / "shaper_delays.csv").exists():
        stalls = stallmon.from_shaper_log(out / "shaper_delays.csv", log.t0)
    sensors = {
        c: [json.loads(p.read_text()) for p in sorted(out.glob(f"sensor-{c}-*.json"))]
        for c in CORNERS
    }
    sampled = np.array([sum(s["sampled"] for s in sensors[c]) for c in CORNERS])
    on_bus = {c: [q for _, q, _ in log.corner_released.get(c, [])] for c in CORNERS}
    res = VehicleResult(
        scenario=sc,
        controller_name=ctrl.name,
        params=sc.vehicle.params,
        t=rig["t"],
        s=rig["s"],
        acc=rig["acc"],
        corner_acc=rig["corner_acc"],
        deflection=rig["deflection"],
        tyre_force=rig["tyre_force"],
        tyre_load=rig["tyre_load"],
        u=rig["u"],
        uf=rig["uf"],
        rho=rig["rho"],
        zr=rig["zr"],
        sampled=sampled,
        transmitted=np.array([len(on_bus[c]) for c in CORNERS]),
    )
    d = vehicle_summary(sc, res)
    off = vehicle_summary(sc, simulate_vehicle(sc, ctrl))
    pas = simulate_vehicle(sc, None)
    checks, own, lost = {}, {}, {}
    for c in CORNERS:
        checks[c] = delivery.delivery_check(log.corner(c), h, tau_m, tau_M, stalls)
        mine = sorted({int(q) for s in sensors[c] for q in s.get("released_seq", [])})
        own[c] = bool(sensors[c]) and on_bus[c] == mine  # no frame of c but c's sensor's
        p = out / f"actuator-{c}.npz"
        if p.exists():
            with np.load(p) as a:
                reached = [int(q) for q in a["valid_samples"][:, 0]]
            lost[c] = delivery.due_not_reached(on_bus[c], reached, h, sc.duration_s, tau_M)
    d.update(
        {
            "emulated": True,
            "law": law,
            "bus": bus_desc,
            "sensor_instances": {c: len(sensors[c]) for c in CORNERS},
            "bus_checks": checks,
            "released_by_own_sensor": own,
            "bus_load": buslog.busload(log),
            "bus_errors_in_log": dict(log.errors),
            "bus_log": "bus.log",
            "offline": {
                k: off[k]
                for k in (
                    "heave_rms_mps2",
                    "heave_max_mps2",
                    "pitch_rms_radps2",
                    "pitch_max_radps2",
                    "roll_rms_radps2",
                    "roll_max_radps2",
                    "transmitted",
                )
            }
            | {"transmitted_per_corner": {c: off["corners"][c]["transmitted"] for c in CORNERS}},
            "rms_vs_offline_percent": {
                "heave": _pct(d["heave_rms_mps2"], off["heave_rms_mps2"]),
                "pitch": _pct(d["pitch_rms_radps2"], off["pitch_rms_radps2"]),
            },
            "passive_heave_rms_mps2": rms(pas.acc[:, 0]),
            "passive_pitch_rms_radps2": rms(pas.acc[:, 1]),
            "delay_seeds": corner_seeds(sc.seed),
            # released samples due at a corner's actuator loop within the run, never reached
            "samples_due_not_reached": lost,
            "wall_time_s": wall_s,
            "clock": clock,
        }
    )
    from can_hil.emulator.vehicle_replay import replay_vehicle

    replay = replay_vehicle(sc, ctrl, out)
    d["replay"] = replay
    d["rms_vs_replay_percent"] = (
        None
        if replay is None
        else {
            "heave": _pct(d["heave_rms_mps2"], replay["heave_rms_mps2"]),
            "pitch": _pct(d["pitch_rms_radps2"], replay["pitch_rms_radps2"]),
        }
    )
    for role in ("rig", "shaper"):
        p = out / f"{role}.json"
        if p.exists():
            d[role] = json.loads(p.read_text())
    if sc.delay == "canbus":
        d["network"] = emulated_network(out, log, h, tau_m, tau_M, d.get("shaper", {}))
        d["offline"]["network"] = off.get("network")
    d["actuator"] = {
        c: json.loads((out / f"actuator-{c}.json").read_text())
        for c in CORNERS
        if (out / f"actuator-{c}.json").exists()
    }
    hs = next((ch["host_stalls"] for ch in checks.values() if "host_stalls" in ch), None)
    d["realtime"] = verdict.judge(verdict.load(out), checks, budget, hs, clock=clock)
    verdict.set_aside(d, d["realtime"])
    outcome.write_summary(out, d)
    return d


def emulated_network(
    out: Path, log: buslog.BusLog, h: float, tau_m: float, tau_M: float, shaper: dict
) -> dict[str, Any]:
    """delay = "canbus": per corner the delays measured on the bus (delivery - sample
    instant t0 + seq h, genuine deliveries only) and those the shaper's model requested
    (shaper_delays.csv), against [tau_m, tau_M] (s) and the shaper's analysed bound."""
    from can_hil.can import frames as fr

    rows = np.loadtxt(out / "shaper_delays.csv", delimiter=",", skiprows=1, ndmin=2)
    law = shaper.get("delay_law", {})
    analyses = law.get("analyses", {})
    late = law.get("queued_late_seqs_by_corner", {})
    corners = {}
    for j, c in enumerate(CORNERS):
        name = fr.corner_name(fr.SENSOR_SAMPLE, c)
        rel = {(q, bytes(b)) for _, q, b in log.corner_released.get(c, [])}
        seen: set = set()
        measured = []
        for t, q, b in log.corner_delivered.get(c, []):
            if (q, bytes(b)) in rel and (q, bytes(b)) not in seen and log.t0 is not None:
                seen.add((q, bytes(b)))
                measured.append(t - (log.t0 + q * h))
        mine = rows[rows[:, 5] == j] if rows.size else rows
        a = analyses.get(name, {})
        corners[c] = {
            "frame": name,
            "can_id": fr.frame_id(name),
            "measured": delay_stats(np.array(measured), tau_m, tau_M),
            "modeled": delay_stats(mine[:, 2] if mine.size else np.array([]), tau_m, tau_M),
            "analysed_best_s": a.get("best_delay_s"),
            "analysed_worst_s": a.get("worst_delay_s"),
            "queued_late_seqs": late.get(c, []),
        }
    return {
        "law": "canbus",
        "corners": corners,
        "modeled_bus_load": law.get("modeled_bus_load"),
        "modeled_frames": law.get("modeled_frames"),
        "source": "bus.log (measured) and shaper_delays.csv requested_delay_s (modeled); "
        "analysis: shaper.json delay_law.analyses",
    }


def _delay_rows(net: dict[str, Any], which: str) -> list[str]:
    rows = {
        c: {
            **v[which],
            "frame": v["frame"],
            "can_id": v["can_id"],
            "analysed_worst_s": v["analysed_worst_s"] or float("nan"),
        }
        for c, v in net["corners"].items()
    }
    return [f"  {k:<20}  {v}" for k, v in format_delays(rows, which)]


def format_vehicle_run(d: dict[str, Any]) -> str:
    """The text form: every number with its unit; the real-time verdict in the first
    line, the source in the second.  A run outside its budget prints the verdict, the
    timing and the bus figures, never its ride numbers nor their comparison with
    offline (they are not valid)."""
    v = d["realtime"]
    ident = (
        f"emulated full-vehicle run: controller {d['controller']} | {d['road']} | fault "
        f"{d['fault']} | seed {d['seed']} (delay seeds {d['delay_seeds']}) | law {d['law']} | "
        f"bus {d['bus']} | clock {d.get('clock', 'real-time')}"
    )
    load = d["bus_load"].get("bus_load_percent", {})
    nan = float("nan")
    ride: list[str] = []
    corner_lines = []
    for c, ch in d["bus_checks"].items():
        if v["kept"]:
            cd, o = d["corners"][c], d["offline"]
            packets = (
                f"packets {cd['transmitted']} / {cd['sampled']} sampled (offline "
                f"{o['transmitted_per_corner'][c]})"
            )
        else:
            packets = f"packets {ch['released_frames']} released"
        line = (
            f"  {c}: {packets}, {ch['lost']} lost, {ch['duplicated']} dup, in order "
            f"{ch['in_order']}, delay "
            f"{ch.get('delay_min_s', nan) * 1e3:.2f}..{ch.get('delay_max_s', nan) * 1e3:.2f} ms"
            f" ({ch.get('delays_out_of_bounds', 0)} out of [{ch.get('tau_m_s', 0) * 1e3:.0f}, "
            f"{ch.get('tau_M_s', 0) * 1e3:.0f}] ms, {verdict.unexplained(ch)} unexplained), own "
            f"sensor only {d['released_by_own_sensor'][c]}"
        )
        if v["kept"]:
            line += (
                f"; max defl {cd['max_suspension_deflection_m'] * 1e3:.2f} mm, tyre load "
                f"{cd['max_normalized_tyre_load']:.3f}, force {cd['max_applied_force_n']:.0f} N"
            )
        corner_lines.append(line)
    if v["kept"]:
        o, pc = d["offline"], d["rms_vs_offline_percent"]
        ride = [
            f"  heave RMS   {d['heave_rms_mps2']:.4f} m/s^2 (offline {o['heave_rms_mps2']:.4f}, "
            f"{pc['heave']:+.2f} %; passive {d['passive_heave_rms_mps2']:.4f}), max "
            f"{d['heave_max_mps2']:.4f} m/s^2 (offline {o['heave_max_mps2']:.4f})",
            f"  pitch RMS   {d['pitch_rms_radps2']:.4f} rad/s^2 (offline "
            f"{o['pitch_rms_radps2']:.4f}, {pc['pitch']:+.2f} %; passive "
            f"{d['passive_pitch_rms_radps2']:.4f}), max {d['pitch_max_radps2']:.4f} rad/s^2 "
            f"(offline {o['pitch_max_radps2']:.4f})",
            f"  roll RMS    {d['roll_rms_radps2']:.4f} rad/s^2 (offline "
            f"{o['roll_rms_radps2']:.4f})",
        ]
        rp, rpc = d.get("replay"), d.get("rms_vs_replay_percent")
        if rp and rpc:
            ride.append(
                f"  offline replay of its network events: heave RMS "
                f"{rp['heave_rms_mps2']:.4f} m/s^2 ({rpc['heave']:+.2e} %), pitch RMS "
                f"{rp['pitch_rms_radps2']:.4f} rad/s^2 ({rpc['pitch']:+.2e} %)"
            )
    lines = [*verdict.headline(v), ident, *ride, *corner_lines]
    lines.append(
        f"  bus load    {d['bus_load'].get('total_bus_load_percent', 0):.2f} % of 500 kbit/s: "
        + ", ".join(f"{k} {x:.2f} %" for k, x in load.items())
    )
    net = d.get("network")
    if net is not None:
        lines += _delay_rows(net, "measured") + _delay_rows(net, "modeled")
        on = d.get("offline", {}).get("network")
        if on is not None:
            rows = format_delays(on["corners"], "offline")
            lines += [f"  {k:<20}  {v}" for k, v in rows]
            lines.append(f"  offline bus model   {format_bus_load(on['bus_load'])}")
        mb = net.get("modeled_bus_load")
        if mb is not None:
            lines.append(f"  modeled bus load    {100 * mb:.2f} % (background + every frame seen)")
    lines += verdict.timing_lines(v)
    if not v["kept"]:
        lines.append(verdict.not_valid_line())
    return "\n".join(lines)
