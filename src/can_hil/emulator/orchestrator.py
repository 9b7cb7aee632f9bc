"""`can-hil run`: start the bench, rig, shaper, actuator and sensor ECUs as processes.

Runs the scenario in real time on the chosen bus, stops everything cleanly
(also on Ctrl-C or when one process dies: no orphans, a message naming it),
and writes a run folder:
    bus.log            candump-format log of all bus traffic
    rig.npz, rig.json  the rig's time series (1 kHz) and timing
    shaper_delays.csv  every frame's requested and actual delay
    sensor.json, actuator.json, actuator.npz, actuator_rejects.csv
    summary.json       the keys of `can-hil simulate --json` plus the bus checks
    fig*.png           the paper's figures, emulated beside offline
    logs/<role>.log    each process's stderr

A full-vehicle scenario ([vehicle] model = "full") runs the car: the rig on
the 7-DOF plant, one sensor ECU per corner (sensor-FL .. sensor-RR), one
actuator ECU with four loops (or one per corner, actuator_ecus="per-corner"),
actuator-<c>.* per corner, and a summary with the keys of `can-hil simulate
--vehicle full --json` (emulator/vehicle_summary.py).
"""

from __future__ import annotations

import json
import math
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from can_hil.can import buslog
from can_hil.can.bus import BusConfigError, default_bus_config
from can_hil.can.frames import LEAD_S
from can_hil.can.netns import PrivateNetns, netns_available
from can_hil.control.controller import Controller
from can_hil.emulator import delivery, outcome, resources, stallmon, verdict
from can_hil.emulator.rigio import RigIO
from can_hil.emulator.vclock import START_NS, VirtualClockError, VirtualMaster
from can_hil.errors import InputError
from can_hil.model.scenario import Scenario

ROLES = ("bench", "rig", "shaper", "actuator", "sensor")
NAMES = {
    "bench": "bench node",
    "rig": "rig",
    "shaper": "bus shaper",
    "actuator": "actuator ECU",
    "sensor": "sensor ECU",
    "inject": "fault injector",
    "candump": "candump recorder",
    "stallmon": "stall monitor",
}
READY_TIMEOUT_S = 60.0
ACTUATOR_ECUS = ("one", "per-corner")
CLOCKS = ("real-time", "virtual")


def _name(role: str) -> str:
    """A process's name in messages: sensor-FL -> "sensor ECU FL"."""
    base, _, corner = role.partition("-")
    return NAMES[base] + (f" {corner}" if corner else "")


def _roles(full: bool, actuator_ecus: str) -> tuple[str, ...]:
    if not full:
        return ROLES
    from can_hil.can.frames import CORNERS

    act = ("actuator",) if actuator_ecus == "one" else tuple(f"actuator-{c}" for c in CORNERS)
    return ("bench", "rig", "shaper", *act, *(f"sensor-{c}" for c in CORNERS))


class RunFailed(Exception):
    pass


@dataclass
class Proc:
    role: str
    popen: subprocess.Popen
    log_path: Path
    ready: threading.Event = field(default_factory=threading.Event)
    expected_exit: bool = False
    restarted: bool = False  # a replacement started mid-run: may still be joining at the end
    error: str | None = None  # the node's own one-line cause (outcome.NODE_ERROR), if it said

    def cause(self) -> str:
        """': <the node's own error line>' when it named one (on its stdout, else its log)."""
        err = self.error or outcome.last_error(self.log_path)
        return f": {err}" if err else ""

    def tail(self, n: int = 6) -> str:
        try:
            lines = self.log_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return "\n".join("    " + s for s in lines[-n:])


def choose_bus(interface: str | None, channel: str | None) -> tuple[dict[str, str], bool, str]:
    """(env for the children, whether a private netns is needed, description)."""
    env_if = interface or os.environ.get("CAN_INTERFACE")
    if env_if:
        ch = channel or os.environ.get("CAN_CHANNEL", "")
        env = {"CAN_INTERFACE": env_if}
        if ch:
            env["CAN_CHANNEL"] = ch
        need_ns = env_if == "udp_multicast"
        return env, need_ns, f"{env_if} {ch} (configured)"
    import can

    cfg_if = (
        can.util.load_file_config().get("interface")
        if hasattr(can.util, "load_file_config")
        else None
    )
    if cfg_if:
        return {}, cfg_if == "udp_multicast", f"{cfg_if} (python-can config file)"
    try:
        cfg = default_bus_config()
    except BusConfigError as exc:
        raise InputError(str(exc).replace("\n", " ")) from None
    return cfg.env(), cfg.create_netns, f"{cfg.interface} {cfg.channel} ({cfg.reason})"


def _ecu_cmd(role: str, a: dict) -> list[str]:
    role, _, corner = role.partition("-")
    base = [sys.executable, "-m", "can_hil.cli", "ecu", role]
    sc = ["--scenario", a["scenario"], "--duration", str(a["duration"]), "--seed", str(a["seed"])]
    sc += a.get("vehicle_argv", [])
    if corner:
        sc += ["--corner", corner]
    elif role == "actuator" and a.get("full"):
        sc += ["--corner", "all"]
    if a.get("speed_kmh") is not None:
        sc += ["--speed-kmh", str(a["speed_kmh"])]
    if a.get("fault") is not None:
        sc += ["--fault", a["fault"]]
    out = ["--out", str(a["out"])]
    if role == "stallmon":
        return base + out
    if role == "bench":
        return base + ["--log", str(a["out"] / "bus.log"), "--run-id", str(a["run_id"])]
    if role == "rig":
        return base + sc + ["--shm", a["shm"]] + out
    if role == "shaper":
        return (
            base
            + [
                "--controller",
                a["controller"],
                "--seed",
                str(a["seed"]),
                "--duration",
                str(a["duration"]),
            ]
            + (["--scenario", a["scenario"]] if a.get("canbus") else [])
            + (["--vehicle", "full"] if a.get("canbus") and a.get("full") else [])
            + out
        )
    if role == "actuator":
        return (
            base
            + sc
            + ["--controller", a["controller"], "--shm", a["shm"], "--law", a["law"]]
            + out
        )
    if role == "sensor":
        return base + sc + ["--controller", a["controller"], "--shm", a["shm"]] + out
    raise ValueError(role)


@dataclass
class _Plan:
    """What a run will do, decided before anything starts (and refused there when it
    cannot be: InputError, exit 2)."""

    full: bool
    virtual: bool
    env_bus: dict[str, str]
    need_ns: bool
    desc: str
    attacks_at: float | None
    flood: tuple[float, float] | None
    kill_at: float | None
    restart_at: float | None
    bad_at: float | None
    test_stalls: list[tuple[str, float, float]]
    bus_analysis: list[str] | None


def _plan(
    sc: Scenario,
    ctrl: Controller,
    inject: list[str] | None,
    secoc_key: bytes | None,
    actuator_ecus: str,
    interface: str | None,
    channel: str | None,
    clock: str,
) -> _Plan:
    """The run's bus, clock and faults from its options, every refusal first."""
    full = sc.vehicle is not None and sc.vehicle.model == "full"
    _check_full(sc, full, inject, secoc_key, actuator_ecus)
    virtual = _check_clock(clock, inject)
    env_bus, need_ns, desc = choose_bus(interface, channel)
    if secoc_key is not None:  # the sensor and actuator ECUs get the key; the shaper ignores it
        env_bus = {**env_bus, "CAN_HIL_SECOC": "1", "CAN_HIL_SECOC_KEY": secoc_key.hex()}
    if need_ns and not netns_available():
        raise InputError(
            "udp_multicast needs a private network namespace, which needs root "
            "and iproute2; or create vcan0 (modprobe vcan; ip link add dev vcan0 "
            "type vcan; ip link set up vcan0)"
        )
    attacks_at = _attacks_at(inject or [], sc.duration_s)
    if attacks_at is not None and secoc_key is None:
        raise InputError("--inject attacks@T needs --secoc (the attacks target the MAC)")
    if attacks_at is not None and any(s.startswith("bad-frames@") for s in inject or []):
        raise InputError("--inject: attacks@T and bad-frames@T share the injector; use one")
    flood = _flood_at(inject or [], sc.duration_s)
    if flood is not None and (
        attacks_at is not None or any(s.startswith("bad-frames@") for s in inject or [])
    ):
        raise InputError("--inject: flood@T1:T2 shares the injector with attacks/bad-frames")
    kill_at, restart_at, bad_at = _parse_inject(
        [s for s in inject or [] if not s.startswith(("attacks@", "flood@"))], sc.duration_s
    )
    if stallmon.enabled() and not virtual:
        stallmon.default_period()  # a bad CAN_HIL_STALLMON_PERIOD_S is refused here
    test_stalls = verdict.stalls_from_env(sc.duration_s)  # refused here when malformed
    bus_analysis = _canbus_analysis(sc, ctrl, secoc_key is not None, full)  # refused before
    return _Plan(
        full,
        virtual,
        env_bus,
        need_ns,
        desc,
        attacks_at,
        flood,
        kill_at,
        restart_at,
        bad_at,
        test_stalls,
        bus_analysis,
    )


def _clear_folder(out: Path) -> None:
    """The run folder, without the files of an earlier run in it."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "logs").mkdir(exist_ok=True)
    stale = ["bus.log", "candump.log", "summary.json", "rig.npz", "sensor.json", stallmon.FILE]
    # per-process and per-corner files of an earlier run in this folder
    earlier = [
        p.name
        for pat in ("sensor-*", "actuator-*", "actuator_rejects-*", "timing-*")
        for p in out.glob(pat)
    ]
    for name in stale + earlier:
        (out / name).unlink(missing_ok=True)


class _Nodes:
    """The run's processes: how each one starts (its command, namespace, environment,
    clock channel) and how they stop.  `procs` by role."""

    def __init__(
        self,
        out: Path,
        args: dict[str, Any],
        env: dict[str, str],
        ns: PrivateNetns | None,
        vm: VirtualMaster | None,
        say: Any,
    ) -> None:
        self.out, self.args, self.env, self.ns, self.vm, self.say = out, args, env, ns, vm, say
        self.procs: dict[str, Proc] = {}

    def start(self, role: str, extra: list[str] | None = None) -> Proc:
        out, vm, say = self.out, self.vm, self.say
        cmd = (
            _ecu_cmd(role, self.args)
            if role != "inject"
            else [sys.executable, "-m", "can_hil.cli", "ecu", "inject", *(extra or [])]
        )
        if self.ns is not None:
            cmd = self.ns.wrap(cmd)
        lp = out / "logs" / f"{role}.log"
        # the key goes to the ECUs that sign or verify, never to the injector
        penv = self.env if role.startswith(("sensor", "actuator")) else _without_key(self.env)
        ours = theirs = None
        if vm is not None:  # the node's channel to the clock master, inherited
            ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
            penv = {**penv, "CAN_HIL_CLOCK_FD": str(theirs.fileno())}
        p = subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE,
            stderr=open(lp, "ab"),
            env=penv,
            stdin=subprocess.PIPE if role == "bench" else subprocess.DEVNULL,
            text=True,
            start_new_session=True,
            pass_fds=() if theirs is None else (theirs.fileno(),),
        )
        pr = Proc(role, p, lp)
        if vm is not None and ours is not None and theirs is not None:
            theirs.close()
            vm.add(role, ours, lambda: p.poll() is None)

        def pump() -> None:
            for line in p.stdout:  # type: ignore[union-attr]
                if line.startswith("READY"):
                    pr.ready.set()
                elif line.startswith(outcome.NODE_ERROR):  # its cause, for the abort
                    pr.error = line[len(outcome.NODE_ERROR) :].strip()
                elif line.strip():
                    say(line.rstrip())

        threading.Thread(target=pump, daemon=True).start()
        self.procs[role] = pr
        return pr

    def start_candump(self, env_bus: dict[str, str]) -> None:
        """The real can-utils recorder beside ours: candump.log is what a user would see."""
        out = self.out
        ch = env_bus.get("CAN_CHANNEL") or os.environ.get("CAN_CHANNEL", "vcan0")
        cd = subprocess.Popen(
            ["candump", "-L", ch],
            stdout=open(out / "candump.log", "w"),
            stderr=open(out / "logs" / "candump.log", "w"),
            start_new_session=True,
            preexec_fn=resources.preexec_die_with_parent(),
        )
        self.procs["candump"] = Proc("candump", cd, out / "logs" / "candump.log")
        self.procs["candump"].expected_exit = True
        self.procs["candump"].ready.set()

    def start_all(self, plan: _Plan, actuator_ecus: str) -> None:
        """Every node of the run, each on the bus and waiting for START when this returns."""
        if (
            plan.env_bus.get("CAN_INTERFACE") == "socketcan"
            and shutil.which("candump")
            and not plan.virtual
        ):
            self.start_candump(plan.env_bus)
        if stallmon.enabled() and not plan.virtual:  # first in, last out: it witnesses the run
            self.start("stallmon")
        for role in _roles(plan.full, actuator_ecus):
            self.start(role)
        if plan.bad_at is not None:
            self.start("inject", ["--at", str(plan.bad_at)])
        if plan.attacks_at is not None:
            self.start("inject", ["--at", str(plan.attacks_at), "--attacks"])
        if plan.flood is not None:
            self.start("inject", ["--at", str(plan.flood[0]), "--flood-until", str(plan.flood[1])])
        _wait_ready(list(self.procs.values()))

    def stop(self) -> None:
        """The end of a run: STOP to the bench (real time), then every node in turn, the
        stall monitor last; a node that exits with an error fails the run."""
        procs = self.procs
        if self.vm is None:
            procs["bench"].popen.stdin.write("stop\n")  # type: ignore[union-attr]
        procs["bench"].popen.stdin.close()  # type: ignore[union-attr]
        if "candump" in procs:
            try:
                procs["bench"].popen.wait(timeout=10)
            except subprocess.TimeoutExpired:
                raise RunFailed("the bench node did not stop within 10 s") from None
            time.sleep(0.2)
            procs["candump"].popen.send_signal(signal.SIGINT)
        # the stall monitor goes last: it witnesses every other process to its end
        for pr in sorted(procs.values(), key=lambda p: p.role == "stallmon"):
            if pr.role == "stallmon":
                pr.popen.send_signal(signal.SIGTERM)
            if not pr.ready.is_set():  # e.g. a restarted ECU still starting: not needed now
                pr.expected_exit = True
                pr.popen.terminate()
            elif pr.restarted:  # it may have missed the STOP while joining: a short grace
                try:
                    pr.popen.wait(timeout=3)
                except subprocess.TimeoutExpired:
                    pr.expected_exit = True
                    pr.popen.terminate()
            try:
                pr.popen.wait(timeout=10)
            except subprocess.TimeoutExpired:
                raise RunFailed(f"the {_name(pr.role)} did not stop within 10 s") from None
            if pr.popen.returncode != 0 and not pr.expected_exit:
                raise RunFailed(
                    f"the {_name(pr.role)} exited with code {pr.popen.returncode}"
                    f"{pr.cause()}\n{pr.tail()}"
                )


def _run_nodes(
    nodes: _Nodes, sc: Scenario, plan: _Plan, rec: outcome.Progress, progress: bool
) -> None:
    """The scene, from START to the rig's last step: the clock master in virtual time,
    else the bench's START and the supervision loop in real time."""
    procs, say = nodes.procs, nodes.say
    say(
        f"can-hil run: {len(procs)} processes ready; running {sc.describe()} in "
        + ("virtual time (lock-step)" if plan.virtual else "real time")
    )
    if nodes.vm is not None:  # the clock master runs the nodes to their end
        rec.start_virtual(START_NS + round(LEAD_S * 1e9))
        faults = _faults(nodes.vm, procs, nodes.start, say, plan.kill_at, plan.restart_at)
        _run_virtual(nodes.vm, sc, say if progress else None, faults, procs)
        return
    procs["bench"].popen.stdin.write("start\n")  # type: ignore[union-attr]
    procs["bench"].popen.stdin.flush()  # type: ignore[union-attr]
    _supervise(nodes, sc, plan, rec, progress)


def _supervise(
    nodes: _Nodes, sc: Scenario, plan: _Plan, rec: outcome.Progress, progress: bool
) -> None:
    """Real time: watch the run until the rig is done, injecting the planned faults at
    their scene times; a node that dies fails the run."""
    procs, say = nodes.procs, nodes.say
    kill_at, restart_at, test_stalls = plan.kill_at, plan.restart_at, list(plan.test_stalls)
    t0 = time.monotonic() + 0.5
    rec.t0_monotonic = t0
    end = t0 + sc.duration_s
    killed = restarted = False
    last_print = 0.0
    while True:
        t = time.monotonic()
        scene = t - t0
        if kill_at is not None and not killed and scene >= kill_at:
            procs["sensor"].expected_exit = True
            procs["sensor"].popen.kill()
            killed = True
            say(f"can-hil run: injected fault: killed the sensor ECU at {scene:.2f} s")
        if restart_at is not None and killed and not restarted and scene >= restart_at:
            nodes.start("sensor").restarted = True
            restarted = True
            say(f"can-hil run: restarted the sensor ECU at {scene:.2f} s")
        for st in [s for s in test_stalls if scene >= s[1]]:
            _stall(procs, *st, say)
            test_stalls.remove(st)
        _check_alive(procs, t < end - 0.05)
        if procs["rig"].popen.poll() == 0 and t >= end:
            break
        if t > end + 15:
            raise RunFailed("the rig did not finish within 15 s of the scenario's end")
        if progress and t - last_print >= 1.0 and scene > 0:
            say(f"  scene time {min(scene, sc.duration_s):5.1f} / {sc.duration_s:.1f} s")
            last_print = t
        time.sleep(0.05)


def run_emulation(
    sc: Scenario,
    ctrl: Controller,
    ctrl_spec: str,
    out: Path,
    *,
    interface: str | None = None,
    channel: str | None = None,
    law: str = "numpy",
    inject: list[str] | None = None,
    speed_kmh: float | None = None,
    fault: str | None = None,
    scenario_spec: str = "bump",
    progress: bool = True,
    secoc_key: bytes | None = None,
    vehicle_argv: list[str] | None = None,
    actuator_ecus: str = "one",
    budget: verdict.Budget | None = None,
    clock: str = "real-time",
) -> dict:
    """Run the scenario through the node processes; the summary (summarize, or
    summarize_vehicle), with the real-time verdict against `budget` (verdict.Budget()
    when None) in its `realtime` key.

    Stages: the plan (every refusal before anything starts), the folder, what the run
    owns on the machine (namespace, shared memory, its claim), the nodes started, the
    scene run, the nodes stopped; whatever happens, what it owns is released and a run
    that stopped says so in its folder; then the summary."""
    plan = _plan(sc, ctrl, inject, secoc_key, actuator_ecus, interface, channel, clock)
    _clear_folder(out)
    shm = f"canhil-{os.getpid()}-{secrets.token_hex(3)}"
    args = {
        "scenario": scenario_spec,
        "duration": sc.duration_s,
        "seed": sc.seed,
        "speed_kmh": speed_kmh,
        "fault": fault,
        "out": out,
        "shm": shm,
        "controller": ctrl_spec,
        "law": law,
        "run_id": secrets.randbelow(65536),
        "canbus": plan.bus_analysis is not None,
        "full": plan.full,
        "vehicle_argv": list(vehicle_argv or []),
    }
    # every node dies with this process (emulator/resources.py)
    env = {
        **os.environ,
        **plan.env_bus,
        "PYTHONUNBUFFERED": "1",
        resources.PARENT_ENV: str(os.getpid()),
    }
    reclaimed = resources.reclaim()
    if reclaimed:
        print(reclaimed, file=sys.stderr, flush=True)
    ns = PrivateNetns() if plan.need_ns else None
    claim = resources.Claim(ns.name if ns else None, shm, out)
    claim.write()
    io = RigIO(shm, create=True)
    vm = VirtualMaster() if plan.virtual else None
    say = (lambda m: print(m, file=sys.stderr, flush=True)) if progress else (lambda m: None)
    nodes = _Nodes(out, args, env, ns, vm, say)
    old_term = signal.signal(signal.SIGTERM, _raise_interrupt)
    t_start = time.monotonic()
    # how far the run got, for the record of a run that stopped (emulator/outcome.py)
    rec = outcome.Progress(clock=clock, duration_s=sc.duration_s)
    if vm is not None:
        rec.virtual_now = lambda: vm.T
    desc = plan.desc
    try:
        if ns is not None:
            ns.create()
        # what this run owns on the machine, so a user (or a test beside other runs)
        # can tell its namespace and shared-memory block from another run's
        outcome.write_atomic(
            out / "logs" / "resources.json",
            json.dumps({"pid": os.getpid(), "netns": ns.name if ns else None, "shm": shm}) + "\n",
        )
        if ns is not None:
            desc = (
                f"{plan.env_bus.get('CAN_INTERFACE')} {plan.env_bus.get('CAN_CHANNEL', '')} "
                f"in private network namespace {ns.name}"
            )
        say(f"can-hil run: bus {desc}")
        for line in plan.bus_analysis or []:
            say(f"can-hil run: {line}")
        nodes.start_all(plan, actuator_ecus)
        _run_nodes(nodes, sc, plan, rec, progress)
        nodes.stop()
    except KeyboardInterrupt:
        rec.stop("interrupted", f"interrupted by {_SIGNAL_SEEN[0]}")
        _abort(nodes.procs)
        raise
    except RunFailed as exc:
        rec.stop("aborted", str(exc).split("\n")[0])
        _abort(nodes.procs)
        raise
    except BaseException as exc:
        rec.stop("aborted", f"{type(exc).__name__}: {exc}")
        raise
    finally:
        signal.signal(signal.SIGTERM, old_term)
        try:
            _terminate(nodes.procs)
            if ns is not None:
                ns.delete()
        finally:
            io.close(unlink=True)
            claim.release()
            if rec.outcome is not None:  # stopped: the folder says what it holds, and why
                outcome.write_stopped(out, rec, desc, say=lambda m: print(m, file=sys.stderr))
    return _summary(sc, ctrl, out, plan.full, law, desc, time.monotonic() - t_start, budget,
                    clock, rec)  # fmt: skip


def _summary(
    sc: Scenario,
    ctrl: Controller,
    out: Path,
    full: bool,
    law: str,
    desc: str,
    wall: float,
    budget: verdict.Budget | None,
    clock: str,
    rec: outcome.Progress,
) -> dict:
    """The completed run's summary.json (summarize, or summarize_vehicle), written
    atomically; a disk that fails it makes the run an aborted one, recorded as such."""
    try:
        if full:
            from can_hil.emulator.vehicle_summary import summarize_vehicle

            summary = summarize_vehicle(
                sc, ctrl, out, law=law, bus_desc=desc, wall_s=wall, budget=budget, clock=clock
            )
        else:
            summary = summarize(
                sc, ctrl, out, law=law, bus_desc=desc, wall_s=wall, budget=budget, clock=clock
            )
    except OSError as exc:  # a full or read-only disk: the run folder says so if it can
        rec.stop("aborted", f"writing the summary: {outcome.os_error_text(exc)}")
        outcome.write_stopped(out, rec, desc, say=lambda m: print(m, file=sys.stderr))
        raise RunFailed(rec.reason) from None
    summary.update(rec.completed(summary))
    outcome.write_summary(out, summary)
    return summary


def _stall(procs: dict[str, Proc], role: str, at: float, ms: float, say) -> None:
    """verdict.STALL_ENV: stop `role`'s process group for `ms` ms (a deliberate miss)."""
    pr = procs.get(role)
    if pr is None:
        raise InputError(f"{verdict.STALL_ENV}: no process {role!r} in this run")
    try:
        os.killpg(pr.popen.pid, signal.SIGSTOP)
        try:
            time.sleep(ms * 1e-3)
        finally:
            os.killpg(pr.popen.pid, signal.SIGCONT)
    except ProcessLookupError:  # it has ended: nothing to stop (_check_alive tells why)
        return
    say(f"can-hil run: {verdict.STALL_ENV}: stopped the {_name(role)} for {ms:g} ms at {at:g} s")


def _check_clock(clock: str, inject: list[str] | None) -> bool:
    """True for virtual time; what it cannot run is refused before anything starts."""
    if clock not in CLOCKS:
        raise InputError(f"--clock must be one of {', '.join(CLOCKS)}")
    if clock != "virtual":
        return False
    for s in inject or []:
        if s.startswith("attacks@"):  # its timing is the real-time race against the shaper
            raise InputError(
                f"--inject {s}: not in virtual time (--clock virtual runs bad-frames@T, "
                "kill-sensor@T1[:T2] and flood@T1:T2; use the real-time clock for attacks)"
            )
    return True


def _faults(
    vm: VirtualMaster,
    procs: dict[str, Proc],
    start: Any,
    say: Any,
    kill_at: float | None,
    restart_at: float | None,
) -> list[tuple[float, Any]]:
    """kill-sensor@T1[:T2] in virtual time: (scene time s, action) for the clock master,
    done between turns (every node waits), so the kill and the restart land at the same
    instant on any host; the restarted sensor joins before time moves on."""
    acts: list[tuple[float, Any]] = []

    def kill() -> None:
        pr = procs["sensor"]
        pr.expected_exit = True
        vm.remove("sensor")
        pr.popen.kill()
        say(f"can-hil run: injected fault: killed the sensor ECU at {kill_at:.2f} s (virtual)")

    def restart() -> None:
        start("sensor").restarted = True
        say(f"can-hil run: restarted the sensor ECU at {restart_at:.2f} s (virtual)")

    if kill_at is not None:
        acts.append((kill_at, kill))
        if restart_at is not None:
            acts.append((restart_at, restart))
    return acts


def _run_virtual(
    vm: VirtualMaster,
    sc: Scenario,
    say: Any,
    faults: list[tuple[float, Any]] | None = None,
    procs: dict[str, Proc] | None = None,
) -> None:
    """Run the nodes in lock-step virtual time: the bench starts the run at the first
    instant and stops it when the rig has done its last step; faults: (scene time s,
    action) done when virtual time reaches it."""
    from can_hil.can.frames import LEAD_S

    vm.post("bench", "start", START_NS)
    vm.exit_hook = lambda role: vm.post("bench", "stop", vm.T) if role == "rig" else None
    t0 = START_NS + round(LEAD_S * 1e9)
    shown = [0]

    def progress(t: int) -> None:
        s = (t - t0) // 1_000_000_000
        if say is not None and s > shown[0] and s <= sc.duration_s:
            shown[0] = s
            say(f"  scene time {float(s):5.1f} / {sc.duration_s:.1f} s (virtual)")

    w0 = time.monotonic()
    acts = [(t0 + round(t * 1e9), act) for t, act in faults or []]
    try:
        vm.run(acts, progress=progress)
    except VirtualClockError as exc:  # with a dead node's own cause, if it named one
        why = [pr.cause() for pr in (procs or {}).values() if pr.popen.poll() not in (None, 0)]
        raise RunFailed(str(exc) + next((w for w in why if w), "")) from None
    vm.wall_s = time.monotonic() - w0
    if say is not None:
        say(
            f"can-hil run: virtual time {(vm.T - START_NS) / 1e9:.3f} s in {vm.turns} turns, "
            f"{vm.frames} frames, {vm.wall_s:.2f} s of real time"
        )


def _check_full(
    sc: Scenario, full: bool, inject: list[str] | None, key: bytes | None, actuator_ecus: str
) -> None:
    """What the full-vehicle emulator does not do yet, refused before anything starts."""
    if actuator_ecus not in ACTUATOR_ECUS:
        raise InputError(f"--actuator-ecus must be one of {', '.join(ACTUATOR_ECUS)}")
    if not full:
        if actuator_ecus != "one":
            raise InputError("--actuator-ecus per-corner: only on a full-vehicle scenario")
        return
    if inject:
        raise InputError("--inject is for the quarter car; not with the full vehicle yet")
    if key is not None:
        raise InputError("--secoc is for the quarter car; not with the full vehicle yet")


def _canbus_analysis(
    sc: Scenario, ctrl: Controller, secoc: bool, full: bool = False
) -> list[str] | None:
    """delay = "canbus": the shaper's analysis, run here first (InputError: exit 2); one
    line per analysed sample frame (the full vehicle: one per corner)."""
    if sc.delay != "canbus":
        return None
    from can_hil.control.network import network_bounds
    from can_hil.emulator.canbus_shaper import analyse
    from can_hil.model.network import CanBusConfig

    h, tau_m, tau_M = network_bounds(sc, ctrl)
    law = analyse(sc.canbus or CanBusConfig(), h, tau_m, tau_M, sc.seed, secoc, full)
    return law.lines()


_SIGNAL_SEEN = ["SIGINT"]  # the signal that interrupted the run, for its record


def _raise_interrupt(signum, frame):  # noqa: ARG001
    _SIGNAL_SEEN[0] = signal.Signals(signum).name
    raise KeyboardInterrupt


def _without_key(env: dict[str, str]) -> dict[str, str]:
    return {k: v for k, v in env.items() if k != "CAN_HIL_SECOC_KEY"}


def _attacks_at(specs: list[str], duration: float) -> float | None:
    at = None
    for s in specs:
        if s.startswith("attacks@"):
            try:
                at = float(s.partition("@")[2])
            except ValueError:
                raise InputError(f"bad --inject {s!r}: use attacks@T (scene time in s)") from None
            if not (math.isfinite(at) and 0 < at < duration - 1.0):
                raise InputError(f"--inject attacks@{at}: needs 0 s < T < {duration - 1.0} s")
    return at


def _flood_at(specs: list[str], duration: float) -> tuple[float, float] | None:
    """flood@T1:T2: top-priority frames on the bus from scene time T1 to T2 (s)."""
    out = None
    for s in specs:
        if s.startswith("flood@"):
            a, _, b = s.partition("@")[2].partition(":")
            try:
                out = (float(a), float(b))
            except ValueError:
                raise InputError(
                    f"bad --inject {s!r}: use flood@T1:T2 (scene times in s)"
                ) from None
            if not (math.isfinite(out[0]) and math.isfinite(out[1])):
                raise InputError(f"bad --inject {s!r}: use flood@T1:T2 (scene times in s)")
            if not 0 < out[0] < out[1] < duration:
                raise InputError(f"--inject {s}: needs 0 s < T1 < T2 < {duration} s")
    return out


def _parse_inject(
    specs: list[str], duration: float
) -> tuple[float | None, float | None, float | None]:
    kill_at = restart_at = bad_at = None
    for s in specs:
        try:
            what, _, when = s.partition("@")
            if what == "kill-sensor":
                a, _, b = when.partition(":")
                kill_at = float(a)
                restart_at = float(b) if b else None
            elif what == "bad-frames":
                bad_at = float(when)
            else:
                raise ValueError
        except ValueError:
            raise InputError(
                f"bad --inject {s!r}: use kill-sensor@T1[:T2] or bad-frames@T (scene times in s)"
            ) from None
    for v in (kill_at, restart_at, bad_at):
        if v is not None and not 0 < v < duration:
            raise InputError(f"--inject time {v} s outside the run (0, {duration}) s")
    if kill_at is not None and restart_at is not None and restart_at <= kill_at:
        raise InputError("--inject kill-sensor@T1:T2 needs T2 > T1")
    return kill_at, restart_at, bad_at


def _wait_ready(procs: list[Proc]) -> None:
    end = time.monotonic() + READY_TIMEOUT_S
    for pr in procs:
        while not pr.ready.wait(timeout=0.1):
            if pr.popen.poll() is not None:
                raise RunFailed(
                    f"the {_name(pr.role)} exited with code {pr.popen.returncode} "
                    f"before it was ready{pr.cause()}\n{pr.tail()}"
                )
            if time.monotonic() > end:
                raise RunFailed(
                    f"the {_name(pr.role)} was not ready within "
                    f"{READY_TIMEOUT_S:.0f} s\n{pr.tail()}"
                )


def _check_alive(procs: dict[str, Proc], before_end: bool) -> None:
    for pr in procs.values():
        rc = pr.popen.poll()
        if rc is None or pr.expected_exit:
            continue
        if rc != 0 or (before_end and pr.role.partition("-")[0] in ("rig", "actuator", "bench")):
            raise RunFailed(
                f"the {_name(pr.role)} (pid {pr.popen.pid}) died during the run "
                f"(exit code {rc}){pr.cause()}\n{pr.tail()}"
            )


def _abort(procs: dict[str, Proc]) -> None:
    b = procs.get("bench")
    if b and b.popen.poll() is None:
        try:
            b.popen.stdin.write("abort\n")  # type: ignore[union-attr]
            b.popen.stdin.flush()  # type: ignore[union-attr]
        except (OSError, ValueError):
            pass
        # it records the frames still in flight for 0.3 s, then closes bus.log: what the
        # run recorded until its abort is then on disk, not lost in its buffer
        try:
            b.popen.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            pass


def _terminate(procs: dict[str, Proc]) -> None:
    for pr in procs.values():
        if pr.popen.poll() is None:
            try:
                os.killpg(pr.popen.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + 3
    for pr in procs.values():
        try:
            pr.popen.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            try:
                os.killpg(pr.popen.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            pr.popen.wait()


def replay_offline(sc: Scenario, ctrl: Controller, out: Path) -> dict[str, Any] | None:
    """The offline simulator re-run with the emulated run's network events.

    The offline comparison draws its own delays (same seed, but the shaper's
    guard narrows its bounds, and a busy host delivers some frames later), and
    its trigger, a threshold, flips on tiny differences in y, so it differs
    from the emulated run by the spread of delay realizations (about +-2 % RMS
    on the bump) and more.  The replay releases exactly the samples the sensor
    ECU released (sensor-*.json `released_seq`) and applies each at the step
    it reached the actuator (actuator.npz `valid_samples`: seq, step); and it
    runs the controller as the actuator ECU does: step by step with the run's
    law (actuator.json `law`: the numpy runtime or the C step), on y as the
    frame carries it (the DBC's resolution) and on rho measured from the
    previous step's forces (actuator_ecu.RhoMeter).  So what remains of a
    difference is the emulator's timing: none in virtual time (equal to
    rounding), the rig's and the ECUs' lateness in real time.  `unmatched`: released samples
    that never reached the actuator (lost, or sent while it was in the safe
    state), given a seeded delay; `trigger_disagreements`: samples where the
    rule of eq. 16 on the replay's own y decides otherwise.  Those lie in the
    decayed tail (measured on the bump: 95 % after 3 s, median |y| 1.7e-7, far
    below the frames' resolution of 1e-4 m/s^2 and 1e-6 m, so the emulated
    controller's input is quantized to nearly nothing while the sensor's
    trigger still sees tiny relative changes).  None when the run has no
    actuator or sensor record."""
    from can_hil.control.delay import DISTRIBUTIONS, ReplayDelay
    from can_hil.control.network import network_bounds
    from can_hil.control.trigger import ReplayTrigger
    from can_hil.sim.metrics import rms
    from can_hil.sim.simulate import simulate

    p, sensors = out / "actuator.npz", sorted(out.glob("sensor-*.json"))
    if not p.exists() or not sensors:
        return None
    from can_hil.can import frames as fr
    from can_hil.emulator.actuator_ecu import RhoMeter
    from can_hil.firmware.runtime import make_runtime

    with np.load(p) as a:
        # every valid sample with the step it arrived in, also one a newer sample
        # superseded in the same step (the offline loop delivers both there too)
        acc = a["valid_samples"]
    act = (
        json.loads((out / "actuator.json").read_text()) if (out / "actuator.json").exists() else {}
    )
    released: set[int] = set()
    for f in sensors:
        released.update(int(q) for q in json.loads(f.read_text()).get("released_seq", []))
    # a killed sensor ECU's record may end before its last releases: what reached the
    # actuator was released
    released.update(int(q) for q in acc[:, 0])
    h, tau_m, tau_M = network_bounds(sc, ctrl)
    sps = round(h / sc.step_s)
    arrivals = {int(row[0]) * sps: int(row[1]) for row in acc}
    # a sample that never arrived gets a seeded draw of the scenario's law (uniform for
    # the CAN bus model, whose delays depend on the traffic the emulated run had)
    law = sc.delay if sc.delay in DISTRIBUTIONS else "uniform"
    # a released sample that never reached the controller (lost on the bus, refused by the
    # gate, or after the run's end) is not delivered in the replay either
    net = ReplayDelay(arrivals, tau_m, tau_M, seed=sc.seed, distribution=law, lost="drop")
    # the actuator's supervision: its safe-state entries and exits, at their steps
    safe = {round(t / sc.step_s): what for t, what in act.get("events", [])}
    trig = ReplayTrigger(ctrl.trigger.eps, ctrl.trigger.Omega, released)
    meter = RhoMeter(ctrl.rho_bounds[1])

    def carry(i: int, y: np.ndarray) -> np.ndarray:  # y as the SensorSample frame has it
        d = fr.decode(fr.encode_sensor_sample(i, float(y[0]), float(y[1]), 0, clip=True))
        return np.array([float(d["BodyAccel"]), float(d["SuspDefl"])])

    rt = make_runtime(ctrl, sc.step_s, act.get("law", "numpy"))
    r = simulate(
        sc,
        ctrl,
        runtime=rt,
        delay=net,
        trigger=trig,
        measure=meter.update,
        carry=carry,
        safe=safe,
    )
    return {
        "rms_accel_mps2": rms(r.accel),
        "transmitted": r.transmitted,
        "matched": net.matched,
        "unmatched": net.unmatched,
        "trigger_disagreements": trig.disagreements,
        "source": "sensor-*.json released_seq and actuator.npz valid_samples (seq, arrival "
        "step) replayed by the offline simulator step by step with the run's control law, "
        "DBC-quantized y and measured rho",
    }


class _Run:
    """Adapter so plots.write_figures can draw an emulated run."""

    def __init__(self, name: str, d: dict, release_time: np.ndarray) -> None:
        self.controller_name = name
        self.t, self.accel, self.deflection = d["t"], d["accel"], d["deflection"]
        self.tyre_load, self.uf = d["tyre_load"], d["uf"]
        self.release_time = release_time


def summarize(
    sc: Scenario,
    ctrl: Controller,
    out: Path,
    *,
    law: str = "numpy",
    bus_desc: str = "",
    wall_s: float | None = None,
    budget: verdict.Budget | None = None,
    clock: str = "real-time",
) -> dict:
    """summary.json: the simulate --json keys from the rig and the bus log, plus checks,
    and `realtime`, the verdict on the run's timing (emulator/verdict.py); outside the
    budget, the ride numbers are set aside under verdict.RIDE_NOT_VALID."""
    from can_hil.control.network import network_bounds
    from can_hil.sim.metrics import rms, run_summary
    from can_hil.sim.metrics import summary as metrics_summary
    from can_hil.sim.plots import write_figures
    from can_hil.sim.simulate import simulate

    rig = dict(np.load(out / "rig.npz"))
    sensors = [json.loads(p.read_text()) for p in sorted(out.glob("sensor-*.json"))]
    sensor = {
        "sampled": sum(s["sampled"] for s in sensors),
        "released": sum(s["released"] for s in sensors),
        "instances": len(sensors),
    }
    src = out / "candump.log" if (out / "candump.log").exists() else out / "bus.log"
    log = buslog.read(src)
    h, tau_m, tau_M = network_bounds(sc, ctrl)
    stalls = stallmon.load(out)
    # virtual time has no host stalls: the shaper's record is a real-time witness only
    real = clock != "virtual"
    if stalls is None and real and log.t0 is not None and (out / "shaper_delays.csv").exists():
        stalls = stallmon.from_shaper_log(out / "shaper_delays.csv", log.t0)
    checks = delivery.delivery_check(log, h, tau_m, tau_M, stalls)
    d: dict[str, Any] = {"controller": ctrl.name}
    d.update(
        metrics_summary(
            rig["accel"],
            rig["deflection"],
            rig["tyre_load"],
            rig["uf"],
            int(sensor.get("sampled", 0)),
            len(log.released),
            dt=float(rig["t"][1] - rig["t"][0]) if rig["t"].size > 1 else None,
        )
    )
    off = simulate(sc, ctrl)
    pas = simulate(sc, None)
    offline = run_summary(sc, ctrl.name, off)
    replay = replay_offline(sc, ctrl, out)
    lost_due: list[int] | None = None
    lost_where: dict[str, list[int]] | None = None
    if (out / "actuator.npz").exists():
        with np.load(out / "actuator.npz") as a:
            reached = [int(q) for q in a["valid_samples"][:, 0]]
        sent = sorted({q for _, q, _ in log.released})
        lost_due = delivery.due_not_reached(sent, reached, h, sc.duration_s, tau_M)
        delivered = {q for _, q, _ in log.delivered}
        lost_where = {
            "delivered_on_the_bus": [q for q in lost_due if q in delivered],
            "never_delivered": [q for q in lost_due if q not in delivered],
        }
    d.update(sc.provenance())
    d.update(
        {
            "law": law,
            "bus": bus_desc,
            "sensor_released": sensor.get("released"),
            "sensor_instances": sensor.get("instances"),
            "bus_checks": checks,
            "bus_load": buslog.busload(log),
            "bus_errors_in_log": dict(log.errors),
            "bus_log": src.name,
            "offline_rms_accel_mps2": offline["rms_accel_mps2"],
            "offline_transmitted": offline["transmitted"],
            "passive_rms_accel_mps2": rms(pas.accel),
            "rms_vs_offline_percent": 100 * (d["rms_accel_mps2"] / offline["rms_accel_mps2"] - 1),
            # released samples due at the actuator within the run that never reached it
            "samples_due_not_reached": lost_due,
            "samples_due_not_reached_where": lost_where,
            "replay": replay,
            "rms_vs_replay_percent": None
            if replay is None
            else 100 * (d["rms_accel_mps2"] / replay["rms_accel_mps2"] - 1),
            "wall_time_s": wall_s,
            "clock": clock,
        }
    )
    for role in ("rig", "actuator", "shaper"):
        p = out / f"{role}.json"
        if p.exists():
            d[role] = json.loads(p.read_text())
    d["secoc"] = d.get("actuator", {}).get("secoc")  # None: the data path was not authenticated
    d["realtime"] = verdict.judge(
        verdict.load(out), {"bus": checks}, budget, checks.get("host_stalls"), clock=clock
    )
    verdict.set_aside(d, d["realtime"])
    outcome.write_summary(out, d)
    rel = np.array([t for t, _, _ in log.released]) - (log.t0 or 0.0)
    emu = _Run(f"{ctrl.name} (emulated, {law})", rig, rel)
    off.controller_name = f"{ctrl.name} (offline simulator)"
    write_figures([emu, off, pas], out, source=f"{sc.describe()}; run folder {out}")
    return d


def format_run(d: dict) -> str:
    """The text form of summary.json.  Its first line is the real-time verdict; a run
    outside its budget prints the verdict, the timing and the bus figures, never its
    ride numbers nor their comparison with offline (they are not valid)."""
    c = d["bus_checks"]
    v = d["realtime"]
    ident = (
        f"emulated run: controller {d['controller']} | {d['road']} | fault {d['fault']} | "
        f"seed {d['seed']} | law {d['law']} | bus {d['bus']} | "
        f"clock {d.get('clock', 'real-time')}"
    )
    packets = (
        f"  packets on the bus         {d['transmitted']} released / {d['sampled']} sampled "
        f"(offline {d['offline_transmitted']}), {c['delivered_frames']} delivered, "
        f"{c['lost']} lost, {c['duplicated']} duplicated, in order: {c['in_order']}"
    )
    bus = []
    if "delay_min_s" in c:
        bus.append(
            f"  delivered delay            {c['delay_min_s'] * 1e3:.2f} .. "
            f"{c['delay_max_s'] * 1e3:.2f} ms (bounds {c['tau_m_s'] * 1e3:.0f} .. "
            f"{c['tau_M_s'] * 1e3:.0f} ms), {c['delays_out_of_bounds']} out of bounds"
        )
    if "host_stalls" in c:
        hs = c["host_stalls"]
        bus.append(
            f"  host stalls ({hs['source']}) {hs['count']} over 1 ms, {hs['total_s'] * 1e3:.1f} ms "
            f"in all, longest {hs['max_s'] * 1e3:.1f} ms; late deliveries during stalls "
            f"{c['delays_late_during_stalls']}, unexplained out of bounds "
            f"{c['delays_out_of_bounds_unexplained']}"
        )
    a = d.get("actuator", {})
    if a:
        bus.append(
            f"  actuator rejected frames   {a.get('rejected', {})}; events {a.get('events', [])}"
        )
    bus.append(
        f"  bus load                   {d['bus_load'].get('total_bus_load_percent', 0):.2f}"
        " % of 500 kbit/s"
    )
    timing = [ln for ln in verdict.timing_lines(v) if not ln.startswith("  host stalls")]
    if not v["kept"]:
        return "\n".join(
            [*verdict.headline(v), ident, packets, *bus, *timing, verdict.not_valid_line()]
        )
    ride = [
        f"  RMS body acceleration      {d['rms_accel_mps2']:.4f} m/s^2 (offline simulator "
        f"{d['offline_rms_accel_mps2']:.4f}, {d['rms_vs_offline_percent']:+.2f} %; passive "
        f"{d['passive_rms_accel_mps2']:.4f})",
        *(
            [
                f"  offline replay of its arrivals {d['replay']['rms_accel_mps2']:.4f} m/s^2 "
                f"({d['rms_vs_replay_percent']:+.2f} %; its {d['replay']['transmitted']} releases "
                f"and {d['replay']['matched']} arrivals, {d['replay']['unmatched']} never "
                f"arrived; eq. 16 on its own y decides otherwise at "
                f"{d['replay']['trigger_disagreements']} samples, in the decayed tail)"
            ]
            if d.get("replay")
            else []
        ),
        f"  peak body acceleration     {d['peak_accel_mps2']:.4f} m/s^2",
        f"  max suspension deflection  {d['max_suspension_deflection_m'] * 1e3:.2f} mm",
        f"  max normalized tyre load   {d['max_normalized_tyre_load']:.4f}",
        f"  max actuator force |uf|    {d['max_actuator_force_n']:.1f} N",
    ]
    return "\n".join([*verdict.headline(v), ident, *ride, packets, *bus, *timing])


def clean_dir(p: Path) -> None:
    if p.exists():
        shutil.rmtree(p)
