"""Read a run folder that `can-hil run` (`emulator/orchestrator.py`) wrote.

The folder's summary.json holds the keys of `can-hil simulate --json` plus the bus
checks; rig.npz the rig's 1 kHz time series (SI units: s, m, m/s, N).  The bus log is
decoded on demand: it is the largest file of the folder.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from can_hil.can import buslog
from can_hil.errors import InputError


@dataclass(frozen=True)
class RunFolder:
    """One emulated run: its folder, its summary and the rig's time series."""

    path: Path
    summary: dict[str, Any]  # summary.json
    rig: dict[str, np.ndarray]  # rig.npz: t (s) and the rig's signals, SI units

    def bus_log(self) -> buslog.BusLog:
        """The run's bus traffic decoded through the DBC (candump.log, else bus.log)."""
        src = self.path / "candump.log"
        return buslog.read(src if src.exists() else self.path / "bus.log")


def read_run(path: str | Path) -> RunFolder:
    """The run folder at `path`; InputError with one line when it is not one."""
    p = Path(path)
    summary, rig = p / "summary.json", p / "rig.npz"
    _refuse_stopped(p, summary)
    if not summary.is_file() or not rig.is_file():
        raise InputError(f"{p}: not a run folder of `can-hil run` (no summary.json and rig.npz)")
    try:
        d = json.loads(summary.read_text())
        with np.load(rig) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise InputError(f"{p}: unreadable run folder: {exc}") from None
    return RunFolder(p, d, arrays)


def _refuse_stopped(p: Path, summary: Path) -> None:
    """A run that stopped before its end (summary.json outcome aborted or interrupted,
    emulator/outcome.py) has no results to read: InputError saying why it stopped."""
    try:
        d = json.loads(summary.read_text())
    except (OSError, ValueError):
        return
    if isinstance(d, dict) and d.get("outcome") in ("aborted", "interrupted"):
        at = d.get("stopped_at_scene_s")
        when = f" at scene time {at:.2f} s" if isinstance(at, (int, float)) else ""
        raise InputError(f"{p}: the run was {d['outcome']}{when}: {d.get('reason')}")
