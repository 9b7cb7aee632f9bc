"""Faults of the supervisor and of the machine: nothing left behind, every run recorded.

`can-hil run` killed with SIGKILL takes its node processes with it (the death signal,
emulator/resources.py) and the next run reclaims the namespace and the shared-memory
block it left; a run that stops (a dead node, a full disk) leaves a summary.json that
says why (emulator/outcome.py) and an abort message that names the node's own cause.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from multiprocessing import resource_tracker, shared_memory
from pathlib import Path

import pytest

from can_hil.can.netns import list_netns

pytestmark = [
    pytest.mark.netns,
    pytest.mark.skipif(os.geteuid() != 0, reason="needs root for a private network namespace"),
]

ENV = {**os.environ, "CAN_INTERFACE": "udp_multicast", "CAN_CHANNEL": "239.74.163.2"}
RUN = ("run", "--scenario", "bump", "--controller", "paper")


def _wait_for(pred, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.05)
    return False


def _node_pids(out: Path) -> list[int]:
    """Processes `can_hil.cli ecu ...` whose command line names the folder `out`."""
    pids = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            cmd = (p / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"can_hil.cli" in cmd and b"ecu" in cmd and any(str(out).encode() in c for c in cmd):
            pids.append(int(p.name))
    return pids


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_kill_9_of_the_supervisor_leaves_nothing_and_the_next_run_reclaims(tmp_path):
    reg = tmp_path / "registry"  # this test's claims only: other runs on the machine keep theirs
    env = {**ENV, "CAN_HIL_RUN_REGISTRY": str(reg)}
    out = tmp_path / "killed"
    err = open(tmp_path / "killed.err", "w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "can_hil.cli", *RUN, "--out", str(out), "--duration", "10"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=err,
    )
    # the scene is under way: every node started and the stall monitor forked its loops
    assert _wait_for(lambda: "scene time" in (tmp_path / "killed.err").read_text(), 90)
    assert len(_node_pids(out)) >= 6
    res = json.loads((out / "logs" / "resources.json").read_text())
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert _wait_for(lambda: not _node_pids(out), 2.0), _node_pids(out)
    assert res["netns"] in list_netns()  # a SIGKILL left it: nothing could delete it
    # a block of another dead run, named after its dead owner
    stray = f"canhil-{_dead_pid()}-abcdef"
    shm = shared_memory.SharedMemory(name=stray, create=True, size=64)
    resource_tracker.unregister(shm._name, "shared_memory")  # type: ignore[attr-defined]
    shm.close()

    out2 = tmp_path / "next"
    p = subprocess.run(
        [sys.executable, "-m", "can_hil.cli", *RUN, "--out", str(out2), "--duration", "1"]
        + ["--clock", "virtual", "--quiet"],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    said = [ln for ln in p.stderr.splitlines() if "reclaimed" in ln]
    assert len(said) == 1, p.stderr
    assert f"run pid {res['pid']}" in said[0] and res["netns"] in said[0] and stray in said[0]
    assert res["netns"] not in list_netns()
    assert not (Path("/dev/shm") / stray).exists() and not (Path("/dev/shm") / res["shm"]).exists()
    assert not list(reg.glob("*.json"))  # both runs' claims are gone
    res2 = json.loads((out2 / "logs" / "resources.json").read_text())
    assert res2["netns"] not in list_netns()
    assert json.loads((out2 / "summary.json").read_text())["outcome"] == "completed"


def test_a_live_runs_claim_is_not_reclaimed(tmp_path):
    """A claim whose owner runs (this test process) is left alone, and so is its block."""
    reg = tmp_path / "registry"
    reg.mkdir()
    name = f"canhil-{os.getpid()}-fedcba"
    shm = shared_memory.SharedMemory(name=name, create=True, size=64)
    try:
        from can_hil.emulator.resources import start_time

        claim = {"pid": os.getpid(), "start_time": start_time(os.getpid()), "netns": None}
        (reg / f"{name}.json").write_text(json.dumps({**claim, "shm": name, "out": "/x"}))
        env = {**os.environ, "CAN_HIL_RUN_REGISTRY": str(reg)}
        code = "from can_hil.emulator.resources import reclaim; print(reclaim())"
        p = subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60
        )
        assert p.returncode == 0, p.stderr
        assert p.stdout.strip() == "None"
        assert (Path("/dev/shm") / name).exists() and (reg / f"{name}.json").exists()
    finally:
        shm.close()
        shm.unlink()


@pytest.fixture
def tiny_folder(tmp_path):
    """A 64 kB tmpfs: the run fills it before its end."""
    d = tmp_path / "tiny"
    d.mkdir()
    p = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(d)], check=False)
    if p.returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    yield d
    subprocess.run(["umount", "-l", str(d)], check=False)


def test_a_full_disk_is_named_in_the_abort_message(tiny_folder):
    out = tiny_folder / "run"
    p = subprocess.run(
        [sys.executable, "-m", "can_hil.cli", *RUN, "--out", str(out), "--duration", "3"]
        + ["--clock", "virtual", "--quiet"],
        env=ENV,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 1, p.stderr
    assert "Traceback" not in p.stderr
    abort = [ln for ln in p.stderr.splitlines() if ln.startswith("can-hil: error: run aborted")]
    assert len(abort) == 1, p.stderr
    assert "ENOSPC" in abort[0] and str(out) in abort[0], abort[0]
    assert not _node_pids(out)


def test_a_read_only_run_folder_is_one_line(tmp_path):
    d = tmp_path / "ro"
    d.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(d)]).returncode:
        pytest.skip("cannot mount a tmpfs here")
    try:
        p = subprocess.run(
            [sys.executable, "-m", "can_hil.cli", *RUN, "--out", str(d / "run"), "--quiet"]
            + ["--clock", "virtual"],
            env=ENV,
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        subprocess.run(["umount", "-l", str(d)], check=False)
    assert p.returncode == 1
    assert p.stderr.strip() == f"can-hil: error: run aborted: {d / 'run'}: EROFS (errno 30, " + (
        "Read-only file system)"
    ), p.stderr
