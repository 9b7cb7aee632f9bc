"""`can-hil simulate`: the offline closed loop, one summary per controller."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from can_hil.commands.options import build_scenario, scenario_args, vehicle_args
from can_hil.sim.wk import format_iso2631


def format_summary(d: dict) -> str:
    tr = d["transmission_rate"]
    rows = [
        ("RMS body acceleration", f"{d['rms_accel_mps2']:.4f} m/s^2"),
        ("peak body acceleration", f"{d['peak_accel_mps2']:.4f} m/s^2"),
        ("Wk-weighted RMS a_w", f"{d['aw_rms_mps2']:.4f} m/s^2 (ISO 2631-1)"),
        ("ISO 2631-1 6.3", format_iso2631(d)),
        (
            "max suspension deflection",
            f"{d['max_suspension_deflection_m'] * 1e3:.2f} mm "
            f"({'within' if d['deflection_within_zmax'] else 'EXCEEDS'} zmax = 40 mm)",
        ),
        ("max normalized tyre load", f"{d['max_normalized_tyre_load']:.4f} (must stay < 1)"),
        ("max actuator force |uf|", f"{d['max_actuator_force_n']:.1f} N"),
        ("RMS actuator force", f"{d['rms_actuator_force_n']:.1f} N"),
        (
            "packets",
            f"{d['transmitted']} transmitted / {d['sampled']} sampled"
            + ("" if tr is None else f" (TR {100 * tr:.1f} %)"),
        ),
    ]
    head = (
        f"controller {d['controller']} | {d['road']} | fault {d['fault']} | "
        f"{d['duration_s']} s | seed {d['seed']} | source {d['scenario_source']}"
    )
    w = max(len(k) for k, _ in rows)
    return "\n".join([head] + [f"  {k:<{w}}  {v}" for k, v in rows])


def run(a: argparse.Namespace) -> int:
    from can_hil.control import controller as ctl
    from can_hil.errors import DivergenceError
    from can_hil.jsonsafe import dumps, nonfinite_keys
    from can_hil.sim.metrics import run_summary
    from can_hil.sim.simulate import simulate

    sc = build_scenario(a, full_vehicle=True)
    vs = vehicle_setup(a, sc)
    if vs.model == "full":
        from dataclasses import replace

        return _run_full(a, replace(sc, vehicle=vs))
    runs = []
    # all files first
    ctrls = [(spec, ctl.load(spec)) for spec in a.controller or [ctl.default_for(False)]]
    diverged = 0
    for spec, c in ctrls:
        name = spec if c is None else c.name
        try:
            res = simulate(sc, c)
            d = run_summary(sc, name, res)
            bad = nonfinite_keys(d)
            if bad:
                raise DivergenceError(
                    f"run diverged: controller {name!r}, non-finite {', '.join(bad)}; no metrics"
                )
        except DivergenceError as exc:
            diverged += 1
            print(f"can-hil: error: {exc}", file=sys.stderr, flush=True)
            if a.json:
                out = {"controller": name, "diverged": True, "error": str(exc)}
                print(dumps({**out, **sc.provenance()}), flush=True)
            continue
        runs.append(res)
        print(dumps(d) if a.json else format_summary(d), flush=True)
    if diverged:
        return 1
    if a.plot:
        from can_hil.sim.plots import write_figures

        paths = write_figures(runs, a.plot, source=sc.describe())
        print(f"wrote {len(paths)} figures to {a.plot}", file=sys.stderr)
    return 0


def vehicle_setup(a: argparse.Namespace, sc: Any) -> Any:
    """The scenario's [vehicle] table with the command line's overrides."""
    from can_hil.model.vehicle_setup import with_options

    return with_options(
        sc.vehicle, a.vehicle, a.force_limit_n, a.lag_hz, a.tracks, a.vehicle_preset
    )


def _run_full(a: argparse.Namespace, sc: Any) -> int:
    """`--vehicle full`: the four-corner closed loop (sim/vehicle.py), a summary per controller."""
    from can_hil.control import controller as ctl
    from can_hil.errors import DivergenceError
    from can_hil.jsonsafe import dumps
    from can_hil.sim.vehicle import simulate_vehicle
    from can_hil.sim.vehicle_metrics import format_vehicle, vehicle_summary

    if a.plot:
        from can_hil.errors import InputError

        raise InputError("--plot draws the quarter car's figures; not with --vehicle full")
    ctrls = [(spec, ctl.load(spec)) for spec in a.controller or [ctl.default_for(True)]]
    diverged = 0
    for spec, c in ctrls:
        name = spec if c is None else c.name
        if c is not None and sc.delay == "canbus":
            _print_bus_analysis(sc, c)  # refused here (exit 2) when a corner can exceed tau_M
        try:
            d = vehicle_summary(sc, simulate_vehicle(sc, c))
        except DivergenceError as exc:
            diverged += 1
            print(f"can-hil: error: {exc}", file=sys.stderr, flush=True)
            if a.json:
                out = {"controller": name, "diverged": True, "error": str(exc)}
                print(dumps({**out, **sc.provenance()}), flush=True)
            continue
        print(dumps(d) if a.json else format_vehicle(d), flush=True)
    return 1 if diverged else 0


def _print_bus_analysis(sc: Any, c: Any) -> None:
    """The four corners' response-time analysis on the bus model, before the run."""
    from can_hil.control.busdelay import VehicleBusDelay
    from can_hil.control.network import network_bounds
    from can_hil.model.network import CanBusConfig

    law = VehicleBusDelay(sc.canbus or CanBusConfig(), *network_bounds(sc, c), seed=sc.seed)
    for line in law.lines():
        print(f"can-hil simulate: {c.name}: {line}", file=sys.stderr, flush=True)


def add_subparser(sub: Any) -> argparse.ArgumentParser:
    p = sub.add_parser("simulate", help="offline closed-loop simulation")
    scenario_args(p)
    p.add_argument(
        "--controller",
        action="append",
        help="comfort-sampled (the default on the quarter car) | paper (the default on the "
        "full vehicle) | comfort | passive | controller.json (repeat to compare)",
    )
    p.add_argument("--json", action="store_true", help="one JSON object per run on stdout")
    p.add_argument("--plot", metavar="DIR", help="write PNG figures like the paper's Figs. 4-9")
    vehicle_args(p)
    p.set_defaults(func=run)

    return p
