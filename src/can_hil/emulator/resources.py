"""What a run owns on the machine, and nothing of it outliving its supervisor.

`can-hil run` owns a private network namespace (`canhil-<hex>`), a POSIX
shared-memory block (`/dev/shm/canhil-<pid>-<hex>`) and its node processes.

- Every node dies with the supervisor: a node started by `can-hil run` (the
  environment names its parent in CAN_HIL_PARENT_PID) asks the kernel at start-up
  for SIGKILL when its parent dies (prctl PR_SET_PDEATHSIG), then checks that its
  parent is still the supervisor (it may have died before the request).  The node
  is the process `ip netns exec` exec'd into (no fork in between), so its parent is
  the supervisor itself.  The death signal survives execve and is cleared on fork:
  a node's own forked children (the stall monitor's per-CPU loops) ask again.
- A supervisor killed with SIGKILL cannot delete its namespace or block.  So each
  run records what it owns in a claim, REGISTRY/<netns or shm>.json, before it creates
  it: the owner's pid and its start time (/proc/<pid>/stat field 22, so a reused pid is
  not taken for the owner), the namespace, the block and the run folder.  The next
  `can-hil run` reclaims what a claim names when its owner is dead (`reclaim`), and a
  block `canhil-<pid>-<hex>` whose pid is dead; nothing else, never a live run's.

REGISTRY: $CAN_HIL_RUN_REGISTRY, else /run/can-hil as root, else
<tmp>/can-hil-<uid>.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import fcntl
import json
import os
import re
import signal
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

PARENT_ENV = "CAN_HIL_PARENT_PID"
REGISTRY_ENV = "CAN_HIL_RUN_REGISTRY"
PR_SET_PDEATHSIG = 1
SHM_DIR = Path("/dev/shm")
SHM_NAME = re.compile(r"^canhil-(\d+)-[0-9a-f]+$")


def registry() -> Path:
    """The folder of the claims (see the module's docstring)."""
    env = os.environ.get(REGISTRY_ENV, "").strip()
    if env:
        return Path(env)
    if os.geteuid() == 0 and Path("/run").is_dir():
        return Path("/run/can-hil")
    return Path(tempfile.gettempdir()) / f"can-hil-{os.geteuid()}"


def _prctl() -> Callable[..., int] | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    except OSError:
        return None
    return libc.prctl


def die_with_parent(parent: int | None = None) -> bool:
    """SIGKILL this process when its parent dies; exit at once if `parent` (default:
    $CAN_HIL_PARENT_PID; nothing to do when unset) is no longer it.  True when the
    death signal is set."""
    if parent is None:
        v = os.environ.get(PARENT_ENV, "").strip()
        if not v.isdigit():
            return False
        parent = int(v)
    prctl = _prctl()
    if prctl is None or prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) != 0:
        return False
    if os.getppid() != parent:  # the supervisor died before the request
        print(
            f"can-hil ecu: the supervising process (pid {parent}) is gone; not starting",
            file=sys.stderr,
            flush=True,
        )
        os._exit(1)
    return True


def preexec_die_with_parent() -> Callable[[], None]:
    """A Popen preexec_fn setting the death signal in a child that is no Python node
    (candump); prctl is resolved here, in the parent, so the child only calls it."""
    prctl = _prctl()
    parent = os.getpid()

    def pre() -> None:
        if prctl is not None:
            prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
            if os.getppid() != parent:
                os._exit(1)

    return pre


def start_time(pid: int) -> int | None:
    """Process `pid`'s start time (clock ticks after boot, /proc/<pid>/stat field 22),
    None when there is no such process."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    # field 2 (comm) may hold spaces and parentheses: count after its closing one
    rest = stat[stat.rfind(")") + 2 :].split()
    return int(rest[19])


def alive(pid: int, started: int | None) -> bool:
    """True while process `pid` is the one that started at `started` (None: any)."""
    st = start_time(pid)
    return st is not None and (started is None or st == started)


class Claim:
    """This run's record of what it owns; written before the namespace and the block
    are created, removed after they are deleted."""

    def __init__(self, netns: str | None, shm: str, out: Path) -> None:
        self.path = registry() / f"{netns or shm}.json"
        self.record = {
            "pid": os.getpid(),
            "start_time": start_time(os.getpid()),
            "netns": netns,
            "shm": shm,
            "out": str(out.resolve()),
            "created": time.time(),
        }

    def write(self) -> bool:
        """False when the registry cannot be written (then nothing reclaims this run's
        namespace should it be killed; the run itself goes on)."""
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.path.with_name(self.path.name + ".tmp")
            tmp.write_text(json.dumps(self.record) + "\n")
            os.replace(tmp, self.path)
        except OSError:
            return False
        return True

    def release(self) -> None:
        self.path.unlink(missing_ok=True)


def _node_pids(out: str) -> list[int]:
    """Processes `python -m can_hil.cli ecu ... --out OUT` (a dead run's nodes)."""
    found = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit() or int(p.name) == os.getpid():
            continue
        try:
            argv = (p / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        args = [a.decode(errors="replace") for a in argv]
        if (
            "can_hil.cli" in args
            and "ecu" in args
            and any(a == out or a.startswith(out + "/") for a in args)
        ):
            found.append(int(p.name))
    return found


def _kill(pids: list[int]) -> int:
    n = 0
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
            n += 1
        except ProcessLookupError:
            pass
    return n


def _unlink_shm(name: str) -> bool:
    try:
        (SHM_DIR / name).unlink()
        return True
    except FileNotFoundError:
        return False


def _reclaim_claim(rec: dict[str, Any]) -> list[str]:
    """Delete what a dead run's claim names; what was there, in words."""
    from can_hil.can.netns import NETNS_PREFIX, PrivateNetns, list_netns

    done = []
    out = str(rec.get("out") or "")
    n = _kill(_node_pids(out)) if out else 0
    ns = rec.get("netns")
    if isinstance(ns, str) and ns.startswith(NETNS_PREFIX) and ns in list_netns():
        pn = PrivateNetns(ns, kill_grace_s=0.5)
        pn._created = True  # it exists: delete() kills what is left in it, then removes it
        n += len(pn.kill_processes())
        pn.delete()
        done.append(f"network namespace {ns}")
    shm = rec.get("shm")
    if isinstance(shm, str) and SHM_NAME.match(shm) and _unlink_shm(shm):
        done.append(f"shared memory {shm}")
    if n:
        done.append(f"{n} node process{'es' if n > 1 else ''}")
    return done


def reclaim() -> str | None:
    """Reclaim what dead runs left (see the module's docstring); one line saying what,
    None when there was nothing.  Claims of live runs are left alone; claims are read
    under a lock, so two runs starting at once do not both reclaim one."""
    reg = registry()
    try:
        reg.mkdir(parents=True, exist_ok=True)
        lock = open(reg / ".lock", "w")  # noqa: SIM115 (held for the whole reclaim)
    except OSError:
        return None
    parts: list[str] = []
    with lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        claimed_shm = set()
        for f in sorted(reg.glob("*.json")):
            try:
                rec = json.loads(f.read_text())
                pid, started = int(rec["pid"]), rec.get("start_time")
            except (OSError, ValueError, KeyError, TypeError):
                continue
            claimed_shm.add(rec.get("shm"))
            if alive(pid, started):
                continue
            try:
                what = _reclaim_claim(rec)
            except Exception as exc:  # noqa: BLE001 (a failed reclaim must not stop the run)
                what = [f"not all of it ({exc})"]
            f.unlink(missing_ok=True)
            if what:
                parts.append(f"run pid {pid} ({rec.get('out')}): {', '.join(what)}")
        # a block named after a dead pid, with no claim (its owner died before writing it)
        for p in SHM_DIR.glob("canhil-*") if SHM_DIR.is_dir() else []:
            m = SHM_NAME.match(p.name)
            if m and p.name not in claimed_shm and not alive(int(m.group(1)), None):
                if _unlink_shm(p.name):
                    parts.append(f"run pid {m.group(1)}: shared memory {p.name}")
    if not parts:
        return None
    return "can-hil run: reclaimed what dead runs left: " + "; ".join(parts)
