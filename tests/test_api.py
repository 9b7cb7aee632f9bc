"""The public API (`can_hil/__init__.py`): every name resolves, and the example script of
docs/api.md runs as written (offline part; the emulator part needs a bus)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import can_hil

ROOT = Path(__file__).resolve().parents[1]


def example() -> str:
    text = (ROOT / "docs" / "api.md").read_text()
    section = text.split("## Example", 1)[1]
    m = re.search(r"```python\n(.*?)```", section, re.S)
    assert m, "docs/api.md: no python block under ## Example"
    return m.group(1)


def test_readme_example_runs(tmp_path: Path) -> None:
    text = (ROOT / "README.md").read_text()
    m = re.search(r"## Python API.*?```python\n(.*?)```", text, re.S)
    assert m, "README.md: no python block under ## Python API"
    script = tmp_path / "readme.py"
    script.write_text(m.group(1))
    p = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, cwd=tmp_path, timeout=300
    )
    assert p.returncode == 0, p.stderr
    ctrl = can_hil.load_controller("comfort-sampled")
    assert ctrl is not None
    res = can_hil.simulate(can_hil.load_scenario("bump"), ctrl)
    want = f"{res.transmitted} of {res.sampled} samples sent; certified gamma {ctrl.gamma}\n"
    assert p.stdout == want


def test_every_public_name_resolves() -> None:
    assert can_hil.__all__[0] == "__version__"
    for name in can_hil.__all__:
        assert getattr(can_hil, name) is not None, name
    assert can_hil.load_scenario is can_hil.model.scenario.load
    assert set(can_hil.__all__) <= set(dir(can_hil))
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = can_hil.nope  # type: ignore[attr-defined]


def test_import_loads_no_numerical_library() -> None:
    code = (
        "import sys, can_hil; "
        "print(sorted(m for m in ('numpy', 'scipy', 'cvxpy') if m in sys.modules))"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert p.stdout.strip() == "[]"


def test_docs_example_runs(tmp_path: Path) -> None:
    script = tmp_path / "example.py"
    script.write_text(example())
    p = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, cwd=tmp_path, timeout=300
    )
    assert p.returncode == 0, p.stderr
    sc = can_hil.load_scenario("bump")
    ctrl = can_hil.load_controller("comfort-sampled")
    assert ctrl is not None
    res = can_hil.simulate(sc, ctrl)
    # the script printed the numbers this process computes from the same calls
    assert f"max |uf| {np.abs(res.uf).max():.0f} N" in p.stdout
    assert f"{res.transmitted} of {res.sampled} samples sent" in p.stdout
    assert f"certified gamma {ctrl.gamma} " in p.stdout
    assert not (tmp_path / "run-bump").exists()  # no --emulate: no emulator run


def test_read_run(tmp_path: Path) -> None:
    with pytest.raises(can_hil.InputError, match="not a run folder"):
        can_hil.read_run(tmp_path)
    (tmp_path / "summary.json").write_text(json.dumps({"transmitted": 7}))
    np.savez_compressed(tmp_path / "rig.npz", t=np.arange(3) * 1e-3, x=np.ones((4, 4)))
    run = can_hil.read_run(tmp_path)
    assert run.summary == {"transmitted": 7}
    assert sorted(run.rig) == ["t", "x"] and run.rig["x"].shape == (4, 4)
    (tmp_path / "rig.npz").write_text("not a zip")
    with pytest.raises(can_hil.InputError, match="unreadable run folder"):
        can_hil.read_run(tmp_path)


def test_read_run_says_why_a_run_stopped(tmp_path: Path) -> None:
    d = {"outcome": "aborted", "reason": "the rig died", "stopped_at_scene_s": 1.25}
    (tmp_path / "summary.json").write_text(json.dumps(d))
    np.savez_compressed(tmp_path / "rig.npz", t=np.arange(3) * 1e-3)
    with pytest.raises(can_hil.InputError, match="was aborted at scene time 1.25 s: the rig died"):
        can_hil.read_run(tmp_path)
