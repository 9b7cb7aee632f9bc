"""`can-hil run --log-format asc`: one short run in virtual time; bus.asc beside bus.log
holds the same frames and load, and summary.json carries the ISO 2631-1 6.3 keys of
the rig's record (sim/metrics.summary)."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from can_hil.can import buslog
from can_hil.can.netns import list_netns
from can_hil.sim import wk

pytestmark = [
    pytest.mark.netns,
    pytest.mark.skipif(os.geteuid() != 0, reason="needs root for a private network namespace"),
]

ENV = {**os.environ, "CAN_INTERFACE": "udp_multicast", "CAN_CHANNEL": "239.74.163.2"}


def test_run_writes_an_asc_copy_and_iso2631_keys(tmp_path):
    out = tmp_path / "run"
    args = ["run", "--scenario", "bump", "--controller", "paper", "--duration", "3"]
    args += ["--clock", "virtual", "--quiet", "--json", "--log-format", "asc", "--out", str(out)]
    p = subprocess.run(
        [sys.executable, "-m", "can_hil.cli", *args],
        env=ENV,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    a, b = buslog.read(out / "bus.log"), buslog.read(out / "bus.asc")
    assert d["bus_log_copy"] == {
        "file": "bus.asc",
        "format": "Vector ASC",
        "frames": len(a.frames),
        "from": "bus.log",
    }
    assert json.loads((out / "summary.json").read_text())["bus_log_copy"] == d["bus_log_copy"]
    assert [(m.arbitration_id, bytes(m.data)) for _, m, _ in a.frames] == [
        (m.arbitration_id, bytes(m.data)) for _, m, _ in b.frames
    ]
    la, lb = buslog.busload(a), buslog.busload(b)
    assert lb["total_bus_load_percent"] == pytest.approx(la["total_bus_load_percent"], rel=1e-5)
    rig = np.load(out / "rig.npz")
    ref = wk.iso2631(rig["accel"], float(rig["t"][1] - rig["t"][0]))
    for k, v in ref.items():
        assert d[k] == pytest.approx(v, rel=1e-12), k
    res = json.loads((out / "logs" / "resources.json").read_text())
    assert res["netns"] not in list_netns()
