"""The command line: output contract and one-line errors for bad input."""

import json

import pytest

from can_hil.cli import main

REQUIRED = {
    "controller",
    "rms_accel_mps2",
    "peak_accel_mps2",
    "sampled",
    "transmitted",
    "transmission_rate",
    "max_suspension_deflection_m",
    "max_normalized_tyre_load",
    "max_actuator_force_n",
}


def test_simulate_json_contract(capsys):
    assert main(["simulate", "--json", "--controller", "paper", "--controller", "passive"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    runs = [json.loads(s) for s in lines]
    assert [r["controller"] for r in runs] == ["paper", "passive"]
    for r in runs:
        assert REQUIRED <= set(r)
    assert runs[0]["sampled"] == 500 and 0 < runs[0]["transmitted"] < 500
    assert runs[0]["transmission_rate"] == pytest.approx(runs[0]["transmitted"] / 500)
    assert runs[1]["transmission_rate"] is None
    assert runs[0]["rms_accel_mps2"] < runs[1]["rms_accel_mps2"]


def test_simulate_table_has_units(capsys):
    assert main(["simulate", "--duration", "2"]) == 0
    out = capsys.readouterr().out
    assert "m/s^2" in out and " N" in out and "seed 0" in out and "TR" in out


def test_simulate_plots(tmp_path):
    assert main(["simulate", "--duration", "3", "--plot", str(tmp_path)]) == 0
    names = sorted(p.name for p in tmp_path.glob("*.png"))
    assert len(names) == 6 and all((tmp_path / n).stat().st_size > 5000 for n in names)


def test_scenario_file(tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text('name = "mine"\nduration_s = 2.0\n[road]\ntype = "sine"\nspeed_kmh = 20\n')
    assert main(["simulate", "--scenario", str(f), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["scenario"] == "mine" and d["duration_s"] == 2.0


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--speed-kmh", "-5"], "speed"),
        (["--speed-kmh", "0"], "speed"),
        (["--scenario", "moon"], "unknown scenario"),
        (["--controller", "nope.json"], "unknown controller"),
        (["--fault", "sin:x"], "--fault"),
        (["--duration", "0"], "duration"),
    ],
)
def test_bad_input_one_line_error(args, needle, run_cli):
    p = run_cli("simulate", *args)
    assert p.returncode == 2
    err = p.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("can-hil: error:") and needle in err[0]
    assert "Traceback" not in p.stderr


def test_bad_scenario_values(tmp_path, run_cli):
    f = tmp_path / "bad.toml"
    f.write_text("[network]\ntau_m_s = 0.05\ntau_M_s = 0.01\n")
    p = run_cli("simulate", "--scenario", str(f))
    assert p.returncode == 2 and "tau_M" in p.stderr and "Traceback" not in p.stderr


def test_report_runs(capsys):
    from can_hil.sim.report import format_report, run_report

    rep = run_report(speeds=(30,), progress=False)
    text = format_report(rep)
    row = rep["rows"][0]
    assert "0.4293" in text and "Fig. 9" in text  # the paper's figure beside ours
    assert f"{row['ours']['ft']['rms']:6.4f}" in text  # our computed figure is printed
    assert row["ours"]["ft"]["rms"] < row["ours"]["passive"]["rms"]


def test_shipped_scenarios_load_and_run():
    from pathlib import Path

    from can_hil.control import controller as ctl
    from can_hil.model.scenario import load
    from can_hil.sim.simulate import simulate

    files = sorted(Path(__file__).parent.parent.glob("scenarios/*.toml"))
    assert len(files) >= 4
    for f in files:
        sc = load(str(f))
        from dataclasses import replace

        r = simulate(replace(sc, duration_s=1.0), ctl.load("paper"))
        assert r.sampled == 50, f
