"""Helpers shared by the test files.

`run_cli` (a fixture): `python -m can_hil.cli ARGS` in a subprocess, the way a user
starts it, so the exit code and the one-line error on stderr are the real ones.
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


@pytest.fixture
def run_cli() -> RunCli:
    """The `cli` helper: run_cli("simulate", "--scenario", "bump") -> CompletedProcess."""
    return cli
