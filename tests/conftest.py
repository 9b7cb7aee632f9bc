"""Helpers shared by the test files, and which tests run alone.

`run_cli` (a fixture): `python -m can_hil.cli ARGS` in a subprocess, the way a user
starts it, so the exit code and the one-line error on stderr are the real ones.

`make test` runs the suite in two passes: ``-m "not serial"`` on two pytest-xdist
workers (CPU-bound, deterministic tests; ``--dist loadfile``, so that a module's
fixtures, designs and certificates among them, are computed once), then ``-m serial``
in one process.  A test is ``serial`` when it runs ECU processes against the wall clock
(marker ``netns``: the emulator on a udp_multicast bus), is in a module of
:data:`REALTIME_MODULES` (timed stalls of real processes) or is one of
:data:`REALTIME_TESTS` (a race against a running process), where a second worker would
steal the CPU that the deadlines assume.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable, Mapping

import pytest

RunCli = Callable[..., "subprocess.CompletedProcess[str]"]


def cli(
    *args: str, timeout: float = 180.0, env: Mapping[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    """Run `can-hil ARGS` as a subprocess: stdout and stderr captured as text; `env` is
    added to this process's environment; TimeoutExpired after `timeout` s."""
    return subprocess.run(
        [sys.executable, "-m", "can_hil.cli", *args],
        env={**os.environ, **(env or {})},
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def shm_blocks() -> set[str]:
    """The names of the can-hil shared-memory blocks on this machine (/dev/shm/canhil-*)."""
    from pathlib import Path

    return {p.name for p in Path("/dev/shm").glob("canhil-*")}


@pytest.fixture
def run_cli() -> RunCli:
    """The `cli` helper: run_cli("simulate", "--scenario", "bump") -> CompletedProcess."""
    return cli


#: Modules whose tests measure real time without the netns marker.
REALTIME_MODULES = {"test_stallmon.py"}
#: Single tests that race a real process: a real SIGINT must reach `can-hil sweep` while
#: it runs (on two busy workers the 15 s campaign once finished before the poll saw a part).
REALTIME_TESTS = {"test_sweep.py::test_ctrl_c_keeps_finished_batches_then_resume"}


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "serial: real-time test, run outside the xdist workers (tests/conftest.py)"
    )


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        test = f"{item.path.name}::{item.name}"
        if (
            item.get_closest_marker("netns")
            or item.path.name in REALTIME_MODULES
            or test in REALTIME_TESTS
        ):
            item.add_marker(pytest.mark.serial)
