"""`can-hil ecu ROLE`: start one bus node by hand (python-can config picks the bus)."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from can_hil.commands.options import is_full, scenario_args, vehicle_args, vehicle_scenario
from can_hil.errors import InputError
from can_hil.firmware.runtime import BACKENDS

if TYPE_CHECKING:
    from can_hil.emulator.shaper import Shaper
    from can_hil.model.network import CanBusConfig


def _canbus_shaper(
    h: float, tau_m: float, tau_M: float, seed: int, cfg: CanBusConfig, time_base: str, full: bool
) -> Callable[[float], Shaper]:
    """The factory of the shaper on the CAN bus model (`emulator/canbus_shaper.py`): t0 (s,
    the run's time base) -> CanBusShaper; the secured data path as the environment sets it."""
    from can_hil.can import secured
    from can_hil.emulator.canbus_shaper import CanBusShaper

    def make(t0: float) -> CanBusShaper:
        return CanBusShaper(h, tau_m, tau_M, seed, t0, cfg, secured.enabled(), time_base, full=full)

    return make


def run(a: argparse.Namespace) -> int:
    """One node; under `can-hil run` it dies with the run (emulator/resources.py), and an
    OSError writing its files ends it with one line naming the path and the errno
    (emulator/outcome.py), exit status 1."""
    from can_hil.emulator import outcome, resources

    resources.die_with_parent()
    try:
        return _run(a)
    except OSError as exc:
        out = getattr(a, "out", None)  # the bench writes one file: its bus log
        where = a.log if a.role == "bench" else (f"in {out}" if out else None)
        outcome.node_error(a.role, exc, where)
        return 1


def _run(a: argparse.Namespace) -> int:
    from can_hil.control import controller as ctl

    out = Path(a.out) if getattr(a, "out", None) else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    if a.role == "bench":
        from can_hil.emulator.bench import run_bench

        return run_bench(Path(a.log), a.run_id)
    if a.role == "stallmon":
        from can_hil.emulator.stallmon import run_stallmon

        return run_stallmon(out or Path("."), a.period)
    if a.role == "inject":
        from can_hil.emulator.inject import run_inject

        if a.attacks:
            from can_hil.emulator.inject import run_attacks

            return run_attacks(a.at)
        if a.flood_until is not None:
            from can_hil.emulator.inject import run_flood

            return run_flood(a.at, a.flood_until)
        return run_inject(a.at)
    if a.role == "shaper":
        from can_hil.emulator.shaper import main_shaper

        c = ctl.load(a.controller)
        assert c is not None, "passive has no network to shape"
        h, tm, tM = c.network.h, c.network.tau_m, c.network.tau_M
        canbus, full = None, a.vehicle == "full"
        if a.scenario is not None:  # its bounds, and its bus model if delay = "canbus"
            from can_hil.control.network import network_bounds
            from can_hil.model.network import CanBusConfig
            from can_hil.model.scenario import load

            sc = load(a.scenario)
            h, tm, tM = network_bounds(sc, c)
            if sc.delay == "canbus":
                canbus = sc.canbus or CanBusConfig()
            full = full or (a.vehicle is None and is_full(sc))
        h = a.h if a.h is not None else h
        tm = a.tau_min if a.tau_min is not None else tm
        tM = a.tau_max if a.tau_max is not None else tM
        from can_hil.control.controller import check_network

        check_network(h, tm, tM)
        seed = a.seed or 0
        make = None
        if canbus is not None:
            make = _canbus_shaper(h, tm, tM, seed, canbus, a.time_base, full)
        return main_shaper(h, tm, tM, seed, out, a.duration, a.time_base, a.delay, make=make)
    sc = vehicle_scenario(a)
    corners = _corners(a.role, getattr(a, "corner", None), is_full(sc))
    assert out is not None  # rig, sensor and actuator default to --out .
    if a.role == "rig":
        from can_hil.emulator.rig import main_rig
        from can_hil.emulator.rigio import RigIO
        from can_hil.emulator.vehicle_rig import main_vehicle_rig

        owner = None
        try:
            RigIO(a.shm).close()
        except FileNotFoundError:  # started by hand: the rig owns the I/O block
            owner = RigIO(a.shm, create=True)
        try:
            return (main_vehicle_rig if is_full(sc) else main_rig)(sc, a.shm, out)
        finally:
            if owner is not None:
                owner.close(unlink=True)
    c = ctl.load(a.controller)
    if c is None:
        raise InputError(
            f"the {a.role} ECU needs a controller (passive has no control law or network to run)"
        )
    if a.role == "sensor":
        from can_hil.emulator.sensor_ecu import main_sensor

        return main_sensor(sc, c, a.shm, out, corners[0])
    from can_hil.emulator.actuator_ecu import main_actuator

    return main_actuator(sc, c, a.shm, out, a.law, corners)


def _corners(role: str, corner: str | None, full: bool) -> tuple[str | None, ...]:
    """The corners a node serves: (None,) on the quarter car; on the full vehicle the
    sensor one corner, the actuator one corner or all four (--corner all, its default)."""
    from can_hil.can.frames import CORNERS

    if role == "rig":
        return (None,)
    if not full:
        if corner is not None:
            raise InputError(f"--corner {corner}: only on a full-vehicle scenario")
        return (None,)
    allowed = CORNERS + (("all",) if role == "actuator" else ())
    if corner is None and role == "actuator":
        corner = "all"
    if corner not in allowed:
        raise InputError(
            f"--corner {corner}: the full-vehicle {role} ECU needs one of {', '.join(allowed)}"
        )
    return CORNERS if corner == "all" else (corner,)


def add_subparser(sub: Any) -> argparse.ArgumentParser:
    p = sub.add_parser("ecu", help="start one bus node by hand (python-can config picks the bus)")
    roles = p.add_subparsers(dest="role", required=True)
    for role in ("rig", "sensor", "actuator"):
        r = roles.add_parser(role)
        scenario_args(r)
        r.add_argument("--shm", default="canhil-io", help="rig I/O shared-memory block name")
        r.add_argument("--out", default=".", help="folder for this node's logs")
        vehicle_args(r)
        if role != "rig":
            r.add_argument("--controller", default="paper")
            r.add_argument(
                "--corner",
                help="full vehicle: the corner FL | FR | RL | RR"
                + (" or all (default: four loops in this process)" if role == "actuator" else ""),
            )
        if role == "actuator":
            r.add_argument("--law", choices=BACKENDS, default="numpy")
        r.set_defaults(func=run)
    r = roles.add_parser("shaper")
    r.add_argument("--controller", default="paper", help="source of h, tau_m, tau_M")
    r.add_argument(
        "--scenario",
        help="scenario whose [network] bounds apply and whose delay = 'canbus' selects the "
        "CAN bus model (docs/busmodel.md)",
    )
    r.add_argument(
        "--vehicle",
        choices=("quarter", "full"),
        help="the vehicle whose frames the CAN bus model analyses (default: the scenario's)",
    )
    r.add_argument("--h", type=float, help="sampling period (s)")
    r.add_argument("--tau-min", type=float, help="delay lower bound (s)")
    r.add_argument("--tau-max", type=float, help="delay upper bound (s)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--delay", choices=("uniform", "min", "max"), default="uniform")
    r.add_argument("--duration", type=float, help="stop after this scene time (s)")
    r.add_argument(
        "--time-base",
        choices=("seq", "rx"),
        default="seq",
        help="delay from the sample instant seq*h (run time base) or from reception",
    )
    r.add_argument("--out", default=".")
    r.set_defaults(func=run)
    r = roles.add_parser("bench", help="record the bus and send RunControl (stdin: start/stop)")
    r.add_argument("--log", default="bus.log")
    r.add_argument("--run-id", type=int, default=1)
    r.set_defaults(func=run)
    r = roles.add_parser(
        "stallmon", help="record this machine's scheduling stalls until SIGTERM (stalls.json)"
    )
    r.add_argument(
        "--period", type=float, help="loop period (s; default CAN_HIL_STALLMON_PERIOD_S or 0.002)"
    )
    r.add_argument("--out", default=".")
    r.set_defaults(func=run)
    r = roles.add_parser("inject", help="send malformed frames at scene time --at")
    r.add_argument("--at", type=float, required=True)
    r.add_argument(
        "--attacks",
        action="store_true",
        help="attacks on the authenticated path (forged, tampered, replay, heartbeat, flood)",
    )
    r.add_argument(
        "--flood-until",
        type=float,
        help="flood the bus with top-priority frames from --at to this scene time (s)",
    )
    r.set_defaults(func=run)
    return p
