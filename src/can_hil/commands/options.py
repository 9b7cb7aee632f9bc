"""Arguments and helpers shared by several commands."""

from __future__ import annotations

import argparse
import math

from can_hil.errors import InputError

#: the log formats `can-hil dump` and `can-hil busload` read (can/logfile.py)
LOG_HELP = (
    "Format by suffix: .log candump -L (and any other suffix), .asc, .blf, .csv, .trc, .db "
    "(python-can's readers), .mf4 with asammdf installed; X.gz compressed"
)


def scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="bump", help="bump | random | sine | path/to/file.toml")
    p.add_argument("--speed-kmh", type=float, help="override the scenario's road speed (km/h)")
    p.add_argument("--fault", help="paper | none | 0.5 | sin:MEAN,AMP,OMEGA | steps:T=V,...")
    p.add_argument("--seed", type=int, help="seed of the delay draws (and random road)")
    p.add_argument("--duration", type=float, help="simulated time (s)")


def build_scenario(a: argparse.Namespace, full_vehicle: bool = False):
    """The scenario of --scenario with the command line's overrides.

    full_vehicle: the command can run a `[vehicle] model = "full"` scenario
    (`can-hil simulate`, `can-hil run` and the ecu roles); other commands refuse
    one instead of silently running the quarter car."""
    from dataclasses import replace

    from can_hil.model import scenario as scn
    from can_hil.model.road import check_seed

    sc = scn.load(a.scenario)
    if not full_vehicle and sc.vehicle is not None and sc.vehicle.model == "full":
        raise InputError(
            f'scenario {sc.name!r} is a full-vehicle scenario ([vehicle] model = "full"); '
            "only `can-hil simulate` and `can-hil run` run the full vehicle"
        )
    if a.speed_kmh is not None:
        try:
            sc = sc.with_speed(a.speed_kmh)
        except InputError as exc:
            raise InputError(f"--speed-kmh: {exc}") from None
    if a.fault is not None:
        sc = replace(sc, fault_spec=a.fault)
        sc.fault()
    if a.seed is not None:
        check_seed(a.seed, "--seed")
        road = sc.road
        if hasattr(road, "seed"):
            road = replace(road, seed=a.seed)
        sc = replace(sc, seed=a.seed, road=road)
    if a.duration is not None:
        if not (math.isfinite(a.duration) and a.duration > 0):
            raise InputError(f"--duration must be a finite number > 0 s, got {a.duration}")
        sc = replace(sc, duration_s=a.duration)
        try:
            scn.check(sc)
        except InputError as exc:
            raise InputError(f"--duration: {exc}") from None
    return sc


def check_positive(name: str, v: float | None, hi: float) -> None:
    """A CLI number that must be finite and in (0, hi]."""
    if v is not None and not (math.isfinite(v) and 0 < v <= hi):
        raise InputError(f"{name} must be a number in (0, {hi:g}], got {v}")


def check_count(name: str, v: int | None) -> None:
    if v is not None and v < 0:
        raise InputError(f"{name} must be >= 0, got {v}")


VEHICLE_OPTS = ("vehicle", "vehicle_preset", "tracks", "force_limit_n", "lag_hz")


def vehicle_args(p: argparse.ArgumentParser, choices: bool = True) -> None:
    """--vehicle and the full vehicle's overrides (simulate, run and the ecu roles)."""
    v = p.add_argument_group("full vehicle (docs/vehicle.md)")
    v.add_argument(
        "--vehicle",
        choices=("quarter", "full") if choices else None,
        help="plant: quarter car (default) or the 7-DOF full vehicle (default: the "
        "scenario's [vehicle] model, else quarter)",
    )
    v.add_argument("--vehicle-preset", help="full-vehicle parameters: chen-guo | paper-corners")
    v.add_argument("--tracks", help="both | left (road under the left wheels only)")
    v.add_argument("--force-limit-n", type=float, help="actuator force limit per corner (N)")
    v.add_argument("--lag-hz", type=float, help="actuator first-order bandwidth (Hz)")


def vehicle_scenario(a: argparse.Namespace):
    """build_scenario(full_vehicle=True) with the [vehicle] table's command-line overrides."""
    from dataclasses import replace

    from can_hil.model.vehicle_setup import with_options

    sc = build_scenario(a, full_vehicle=True)
    vs = with_options(
        sc.vehicle,
        getattr(a, "vehicle", None),
        getattr(a, "force_limit_n", None),
        getattr(a, "lag_hz", None),
        getattr(a, "tracks", None),
        getattr(a, "vehicle_preset", None),
    )
    return replace(sc, vehicle=vs)


def vehicle_argv(a: argparse.Namespace) -> list[str]:
    """The vehicle options given on this command line, to pass on to the ECU processes."""
    out: list[str] = []
    for k in VEHICLE_OPTS:
        v = getattr(a, k, None)
        if v is not None:
            out += ["--" + k.replace("_", "-"), str(v)]
    return out


def is_full(sc) -> bool:
    return sc.vehicle is not None and sc.vehicle.model == "full"
