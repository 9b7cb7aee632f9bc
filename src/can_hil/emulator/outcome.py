"""The record of how a run ended, in its summary.json, whatever the ending.

`outcome` is one of OUTCOMES: "completed" (the run ended and kept real time),
"not real time" (it ended outside its budget: exit status 3), "aborted" (a node
died, did not start or stop, or a file could not be written: exit status 1) or
"interrupted" (SIGINT or SIGTERM: exit status 130).  Beside it: `reason` (one line,
None when completed), `stopped_at_scene_s` (scene time s when it stopped; None
before the scene started), `started_at` and `stopped_at` (UTC, ISO 8601) and, for a
run that stopped, `recorded`: what the folder holds up to then, read from its files
(frames in bus.log, the sensor ECUs' samples, the rig's steps, each file's size).

A node that cannot write its files (OSError: ENOSPC, EROFS, EACCES, ...) prints
one line starting with NODE_ERROR naming the path and the errno, to its log and to
its stdout (the supervisor's pipe, which a full disk does not stop), so the abort
message names the cause, not only the exit code.
"""

from __future__ import annotations

import errno as errno_mod
import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from can_hil import jsonsafe

OUTCOMES = ("completed", "aborted", "interrupted", "not real time")
NODE_ERROR = "can-hil node error: "


def _iso(t: float | None) -> str | None:
    if t is None:
        return None
    return datetime.fromtimestamp(t, UTC).isoformat(timespec="milliseconds")


def os_error_text(exc: OSError, path: str | Path | None = None) -> str:
    """'<path>: ENOSPC (errno 28, No space left on device)': the file (the exception's,
    else `path`) and the errno by its name."""
    where = exc.filename if exc.filename is not None else path
    code = exc.errno
    name = errno_mod.errorcode.get(code, str(code)) if code is not None else "OSError"
    what = exc.strerror or str(exc)
    head = f"{where}: " if where is not None else ""
    return f"{head}{name} (errno {code}, {what})"


def node_error(role: str, exc: OSError, where: str | None) -> None:
    """A node's one line on an OSError: to its log (stderr) and to the supervisor
    (stdout).  Without a file name in the exception, `where` names the file or the
    folder the node writes."""
    line = f"{NODE_ERROR}the {role} node could not write its files: " + os_error_text(exc, where)
    for stream in (sys.stderr, sys.stdout):
        try:
            print(line, file=stream, flush=True)
        except (OSError, ValueError):  # a full disk under the log: the pipe still carries it
            pass


def last_error(log_path: Path) -> str | None:
    """The last NODE_ERROR line of a node's log, without the marker; None if none."""
    try:
        lines = log_path.read_text(errors="replace").splitlines()
    except OSError:
        return None
    for s in reversed(lines):
        if s.startswith(NODE_ERROR):
            return s[len(NODE_ERROR) :].strip()
    return None


def write_atomic(path: Path, text: str) -> None:
    """Write through a temporary file renamed over `path`: a reader never sees half."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_summary(out: Path, d: dict[str, Any]) -> None:
    """out/summary.json, atomically."""
    write_atomic(out / "summary.json", jsonsafe.dumps(d, indent=2) + "\n")


@dataclass
class Progress:
    """How far a run got.  Real time: scene time 0 is t0_monotonic (CLOCK_MONOTONIC s);
    virtual time: t0_virtual_ns on the clock master's time virtual_now() (ns)."""

    clock: str
    duration_s: float
    started: float = 0.0  # wall clock s
    t0_monotonic: float | None = None
    t0_virtual_ns: int | None = None
    virtual_now: Callable[[], int] | None = None
    outcome: str | None = None
    reason: str | None = None
    scene_s: float | None = None
    stopped: float | None = None  # wall clock s

    def __post_init__(self) -> None:
        self.started = self.started or time.time()

    def start_virtual(self, t0_ns: int) -> None:
        self.t0_virtual_ns = t0_ns

    def scene(self) -> float | None:
        """Scene time now (s), clipped to [0, duration]; None before the scene started."""
        if self.t0_virtual_ns is not None and self.virtual_now is not None:
            s = (self.virtual_now() - self.t0_virtual_ns) / 1e9
        elif self.t0_monotonic is not None:
            s = time.monotonic() - self.t0_monotonic
        else:
            return None
        return min(max(s, 0.0), self.duration_s)

    def stop(self, outcome: str, reason: str) -> None:
        """The run stopped: the first cause is kept (an abort's cleanup may raise again)."""
        if self.outcome is not None:
            return
        self.outcome, self.reason = outcome, reason
        self.scene_s, self.stopped = self.scene(), time.time()

    def completed(self, summary: dict[str, Any]) -> dict[str, Any]:
        """The outcome keys of a run that ended: completed, or not real time."""
        v = summary.get("realtime") or {}
        kept = bool(v.get("kept", True))
        return {
            "outcome": "completed" if kept else "not real time",
            "reason": None if kept else "; ".join(v.get("reasons") or []) or None,
            "stopped_at_scene_s": self.duration_s,
            "started_at": _iso(self.started),
            "stopped_at": _iso(time.time()),
        }


def recorded(out: Path) -> dict[str, Any]:
    """What a run folder holds, read cheaply from its files (absent: None)."""
    d: dict[str, Any] = {}
    try:
        with open(out / "bus.log", "rb") as f:
            chunks = iter(lambda: f.read(1 << 20), b"")
            d["bus_log_frames"] = sum(c.count(b"\n") for c in chunks)  # one frame a line
    except OSError:
        d["bus_log_frames"] = None
    sampled = released = 0
    sensors = 0
    for p in sorted(out.glob("sensor-*.json")):
        try:
            s = json.loads(p.read_text())
            sampled += int(s.get("sampled", 0))
            released += int(s.get("released", 0))
            sensors += 1
        except (OSError, ValueError, TypeError):
            continue
    d["sensor_samples"] = sampled if sensors else None
    d["sensor_released"] = released if sensors else None
    try:
        d["rig_steps"] = int(json.loads((out / "rig.json").read_text())["steps"])
    except (OSError, ValueError, KeyError, TypeError):
        d["rig_steps"] = None
    files = {}
    for p in sorted(out.rglob("*")):
        try:
            if p.is_file() and not p.name.endswith(".tmp"):
                files[str(p.relative_to(out))] = p.stat().st_size
        except OSError:
            continue
    d["files_bytes"] = files
    return d


def write_stopped(out: Path, rec: Progress, bus: str, say: Callable[[str], Any]) -> None:
    """summary.json of a run that stopped before its end (aborted or interrupted); a
    folder that cannot take it (a full disk) is said in one line, never raised."""
    d = {
        "outcome": rec.outcome,
        "reason": rec.reason,
        "stopped_at_scene_s": rec.scene_s,
        "duration_s": rec.duration_s,
        "clock": rec.clock,
        "bus": bus,
        "started_at": _iso(rec.started),
        "stopped_at": _iso(rec.stopped),
        "wall_time_s": None if rec.stopped is None else rec.stopped - rec.started,
        "recorded": recorded(out),
    }
    try:
        write_summary(out, d)
    except OSError as exc:
        say(f"can-hil run: could not record the run: {os_error_text(exc, out / 'summary.json')}")
