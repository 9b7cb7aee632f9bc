"""`can-hil run`: a scenario through the ECU processes on a CAN bus (the emulator)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from can_hil import jsonsafe
from can_hil.commands.options import scenario_args, vehicle_args, vehicle_argv, vehicle_scenario
from can_hil.control.controller import DEFAULT, DEFAULT_FULL
from can_hil.firmware.runtime import BACKENDS

EPILOG = """\
exit status:
  0  the run ended and kept real time (summary.json realtime.verdict "real-time kept")
  1  the run was aborted (a process died, did not start or did not stop)
  2  bad input (refused before anything started)
  3  the run ended, but not in real time: a node missed deadlines beyond the budget
     (--rt-budget), or the bus delivered outside [tau_m, tau_M] without a host stall
     to explain it; the verdict, its reasons and the timing figures are printed, the
     ride numbers are not valid and summary.json keeps them under "ride_not_valid"
  130  interrupted (Ctrl-C or SIGTERM); every process stopped
summary.json says how the run ended, whatever the ending: "outcome" completed | not
real time | aborted | interrupted, "reason", "stopped_at_scene_s", "started_at" and
"stopped_at" (UTC); an aborted or interrupted run's also "recorded": what the folder
holds until then.  Every node dies with `can-hil run` (also on SIGKILL), and a run
reclaims at its start the network namespace and shared-memory block a killed run
left (one line says so; only a run's whose process is gone).
"""


def run(a: argparse.Namespace) -> int:
    from can_hil.control import controller as ctl
    from can_hil.emulator import verdict
    from can_hil.emulator.orchestrator import RunFailed, format_run, run_emulation
    from can_hil.errors import InputError

    budget = verdict.Budget.parse(a.rt_budget) if a.rt_budget else verdict.Budget()
    sc = vehicle_scenario(a)  # [vehicle] model = "full" or --vehicle full: the car
    full = sc.vehicle is not None and sc.vehicle.model == "full"
    a.controller = a.controller or ctl.default_for(full)
    c = ctl.load(a.controller)
    if c is None:
        raise InputError("the emulator needs a controller (passive has no network to emulate)")
    out = Path(a.out)
    if a.log_format == "trc" and a.secoc:
        raise InputError(
            "--log-format trc cannot hold the CAN FD frames of --secoc (python-can's TRC "
            "writer has no CAN FD): choose asc or blf"
        )
    for suf in LOG_COPY_SUFFIXES:  # a copy from an earlier run in this folder
        (out / f"bus{suf}").unlink(missing_ok=True)
    try:
        d = run_emulation(
            sc,
            c,
            a.controller,
            out,
            interface=a.interface,
            channel=a.channel,
            law=a.law,
            inject=a.inject,
            speed_kmh=a.speed_kmh,
            fault=a.fault,
            scenario_spec=a.scenario,
            progress=not a.quiet,
            secoc_key=_secoc_key(a),
            vehicle_argv=vehicle_argv(a),
            actuator_ecus=a.actuator_ecus,
            budget=budget,
            clock=a.clock,
        )
    except RunFailed as exc:
        print(f"can-hil: error: run aborted: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:  # the run folder itself: read-only, full, not ours
        from can_hil.emulator.outcome import os_error_text

        print(f"can-hil: error: run aborted: {os_error_text(exc, out)}", file=sys.stderr)
        return 1
    copy = _log_copy(out, a.log_format)
    if copy is not None:
        d["bus_log_copy"] = copy
        from can_hil.emulator.outcome import write_atomic

        write_atomic(out / "summary.json", jsonsafe.dumps(d, indent=2) + "\n")
    if a.json:
        print(jsonsafe.dumps(d))
    elif d.get("emulated"):  # the full vehicle's summary
        from can_hil.emulator.vehicle_summary import format_vehicle_run

        print(format_vehicle_run(d))
    else:
        print(format_run(d))
    print(f"run folder: {out}", file=sys.stderr)
    if copy is not None:
        print(
            f"bus log copy: {out / copy['file']} ({copy['frames']} frames, {copy['format']})",
            file=sys.stderr,
        )
    if not d["realtime"]["kept"]:
        print(f"can-hil run: {verdict.NOT_KEPT}: exit status 3", file=sys.stderr)
        return verdict.EXIT_NOT_REAL_TIME
    return 0


LOG_COPY_SUFFIXES = (".asc", ".blf", ".trc")


def _log_copy(out: Path, fmt: str) -> dict[str, Any] | None:
    """--log-format: bus.log (candump, the file the product's own readers take) copied
    into out/bus.<fmt> once the run has ended, through python-can's can.Logger; the
    summary.json key `bus_log_copy` (None for candump: bus.log is that format)."""
    from can_hil.can import logfile

    suf = logfile.WRITE_FORMATS[fmt]
    if suf == ".log" or not (out / "bus.log").is_file():
        return None
    dst = out / f"bus{suf}"
    n = logfile.convert(out / "bus.log", dst)
    return {"file": dst.name, "format": logfile.FORMAT_NAMES[suf], "frames": n, "from": "bus.log"}


def _secoc_key(a: argparse.Namespace) -> bytes | None:
    from can_hil.can import secoc
    from can_hil.errors import InputError

    if not a.secoc:
        if a.secoc_key_file or a.secoc_test_key:
            raise InputError("--secoc-key-file / --secoc-test-key need --secoc")
        return None
    if a.secoc_test_key:
        print("can-hil run: SecOC with the public TEST key (demo only)", file=sys.stderr)
        return secoc.TEST_KEY
    return secoc.load_key(a.secoc_key_file)


def add_subparser(sub: Any) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "run",
        help="run a scenario through the ECU processes on a CAN bus",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    scenario_args(p)
    p.add_argument(
        "--controller",
        default=None,
        help=f"{DEFAULT} (the default on the quarter car: the comfort design certified over "
        f"the whole rho range by the sampled certificate; {DEFAULT_FULL} on the full vehicle) "
        "| comfort | paper | passive | controller.json",
    )
    p.add_argument("--out", default="runs/latest", help="run folder (default runs/latest)")
    p.add_argument(
        "--interface",
        help="python-can interface (default: python-can config, "
        "else socketcan/vcan0, else udp_multicast in a private namespace)",
    )
    p.add_argument("--channel", help="python-can channel")
    p.add_argument(
        "--law",
        choices=BACKENDS,
        default="numpy",
        help="actuator control law: numpy model or the generated C step",
    )
    p.add_argument(
        "--inject",
        action="append",
        help="fault injection: kill-sensor@T1[:T2] | bad-frames@T | attacks@T | flood@T1:T2 "
        "(scene s; attacks need --secoc; a flood starves the data path only on the CAN bus "
        "model, [network] delay = 'canbus')",
    )
    p.add_argument(
        "--secoc",
        action="store_true",
        help="authenticate the sensor data path (AES-128-CMAC, CAN FD frames)",
    )
    p.add_argument("--secoc-key-file", help="SecOC key: 32 hex digits (else $CAN_HIL_SECOC_KEY)")
    p.add_argument(
        "--secoc-test-key", action="store_true", help="use the public test key (demo only)"
    )
    p.add_argument(
        "--actuator-ecus",
        default="one",
        help="full vehicle: one (default: one actuator ECU running the four corners' loops) "
        "| per-corner (four actuator ECU processes)",
    )
    p.add_argument(
        "--rt-budget",
        metavar="SPEC",
        help="the real-time budget the run is judged on, any of miss_ms=1,miss_percent=0.1,"
        "hard_ms=5,unexplained=0 (the defaults): at most miss_percent %% of each node's step "
        "starts more than miss_ms late, none more than hard_ms, at most `unexplained` "
        "deliveries outside [tau_m, tau_M] no witnessed host stall explains (exit status 3 "
        "when outside it)",
    )
    p.add_argument(
        "--clock",
        choices=("real-time", "virtual"),
        default="real-time",
        help="real-time (default: every node on CLOCK_MONOTONIC) | virtual (lock-step: time "
        "advances when every node has done its work; the same result on any host)",
    )
    p.add_argument(
        "--log-format",
        choices=("candump", "asc", "blf", "trc"),
        default="candump",
        help="candump (default: bus.log only) | asc | blf | trc: also bus.asc / bus.blf / "
        "bus.trc, bus.log converted once the run has ended (python-can's writers; trc has "
        "no CAN FD, so not with --secoc); bus.log stays candump",
    )
    vehicle_args(p)
    p.add_argument("--json", action="store_true", help="print summary.json")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=run)
    return p
