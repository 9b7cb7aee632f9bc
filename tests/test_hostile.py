"""The table of hostile inputs (docs/architecture.md): each ends in one line and exit 2 (bad input)
or exit 1 (a run that diverged), never a traceback, never NaN printed as a result."""

import json
import subprocess
import sys
from importlib import resources

import pytest

from can_hil.cli import main


def paper() -> dict:
    return json.loads(resources.files("can_hil").joinpath("data/paper.json").read_text())


def one_error_line(err: str) -> str:
    lines = [s for s in err.strip().splitlines() if s]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith("can-hil: error: ")
    return lines[0]


def run(capsys, args):
    rc = main(args)
    out, err = capsys.readouterr()
    return rc, out, err


def test_controller_not_utf8(tmp_path, capsys):
    f = tmp_path / "c.json"
    f.write_bytes(b'{"format": "can-hil-controller", "name": "\xff\xfe"}')
    rc, _, err = run(capsys, ["simulate", "--controller", str(f)])
    assert rc == 2 and "not UTF-8" in one_error_line(err) and str(f) in err


def test_controller_deeply_nested(tmp_path, capsys):
    f = tmp_path / "c.json"
    f.write_text("[" * 100_000 + "]" * 100_000)
    rc, _, err = run(capsys, ["simulate", "--controller", str(f)])
    assert rc == 2 and "nested too deeply" in one_error_line(err)


def test_controller_deeply_nested_inside_a_field(tmp_path, capsys):
    d = paper()
    d["vertices"][0]["Af"] = json.loads("[" * 900 + "]" * 900)
    f = tmp_path / "c.json"
    f.write_text(json.dumps(d))
    rc, _, err = run(capsys, ["simulate", "--controller", str(f)])
    assert rc == 2 and "vertices[0].Af" in one_error_line(err)


def test_duration_too_long(capsys):
    rc, _, err = run(capsys, ["simulate", "--duration", "1e9"])
    assert rc == 2 and "--duration" in one_error_line(err) and "steps" in err


@pytest.mark.parametrize("v", ["-1", str(2**32), str(2**70)])
def test_seed_out_of_range(capsys, v):
    rc, _, err = run(capsys, ["simulate", "--seed", v])
    assert rc == 2 and "--seed" in one_error_line(err)


@pytest.mark.parametrize("cmd", ["dump", "busload"])
def test_log_with_a_bad_line(tmp_path, capsys, cmd):
    f = tmp_path / "bus.log"
    f.write_text(
        "(1700000000.000000) vcan0 090#0102030405060708\n"
        "(1700000000.010000) vcan0 081#01020304050607\n"
        "(1700000000.020000) vcan0 081#0102XYZ\n"
    )
    rc, _, err = run(capsys, [cmd, str(f)])
    line = one_error_line(err)
    assert rc == 2 and f"{f}:3:" in line and "data" in line


def test_log_not_ascii(tmp_path, capsys):
    f = tmp_path / "bus.log"
    f.write_bytes(b"(1.0) vcan0 081#00\xff\n")
    rc, _, err = run(capsys, ["busload", str(f)])
    assert rc == 2 and f"{f}:1:" in one_error_line(err)


def test_controller_entries_1e300(tmp_path, capsys):
    d = paper()
    d["vertices"][0]["Af"][0][0] = 1e300
    f = tmp_path / "c.json"
    f.write_text(json.dumps(d))
    rc, out, err = run(capsys, ["simulate", "--json", "--controller", str(f)])
    assert rc == 2 and "vertices[0].Af" in one_error_line(err) and "1e+150" in err and out == ""


def unstable(tmp_path):
    d = paper()
    for v in d["vertices"]:
        n = len(v["Af"])
        v["Af"] = [[50.0 * (i == j) for j in range(n)] for i in range(n)]
    f = tmp_path / "unstable.json"
    f.write_text(json.dumps(d))
    return f


def test_unstable_controller_diverges(tmp_path, capsys):
    f = unstable(tmp_path)
    rc, out, err = run(capsys, ["simulate", "--controller", str(f)])
    assert rc == 1 and "diverged" in one_error_line(err)
    assert "nan" not in out.lower() and "inf" not in out.lower()


def test_unstable_controller_json_stays_json(tmp_path, capsys):
    f = unstable(tmp_path)
    rc, out, err = run(
        capsys, ["simulate", "--json", "--controller", str(f), "--controller", "passive"]
    )
    assert rc == 1 and "diverged" in one_error_line(err)
    runs = [
        json.loads(s, parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
        for s in out.splitlines()
    ]
    assert runs[0]["diverged"] is True and "rms_accel_mps2" not in runs[0]
    assert runs[1]["controller"] == "passive" and runs[1]["rms_accel_mps2"] > 0


def test_no_overflow_warnings_on_divergence(tmp_path):
    f = unstable(tmp_path)
    p = subprocess.run(
        [sys.executable, "-W", "error", "-m", "can_hil", "simulate", "--controller", str(f)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 1, p.stderr
    assert "Warning" not in p.stderr and "Traceback" not in p.stderr
    one_error_line(p.stderr)


def test_jsonsafe_never_writes_nan():
    from can_hil.jsonsafe import dumps

    s = dumps({"a": float("nan"), "b": [float("inf"), 1.0]})
    assert json.loads(s) == {"a": None, "b": [None, 1.0]}


@pytest.mark.parametrize("role", ["sensor", "actuator"])
def test_an_ecu_with_the_passive_controller_is_refused(capsys, role):
    rc, _, err = run(capsys, ["ecu", role, "--controller", "passive"])
    assert rc == 2 and "needs a controller" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
