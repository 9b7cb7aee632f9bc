"""`can-hil sweep` on a real Dask LocalCluster with two workers (127.0.0.1)."""

import json
import os
import signal

import numpy as np
import pytest

from can_hil.cli import main
from can_hil.sim.metrics import run_summary
from can_hil.sim.simulate import simulate
from can_hil.sweep import campaign
from can_hil.sweep.spec import load, load_controllers

SPEC = """
[sweep]
name = "t"
seed = 5
repetitions = 6
duration_s = 2.0
batch_size = 10
[grid]
controllers = ["paper", "passive"]
roads = [{ type = "bump" }, { type = "iso8608", road_class = "B" }]
faults = ["paper", "abrupt"]
delays = [{ law = "uniform" }, { law = "max", tau_M_s = 0.03 }]
[random]
speed_kmh = [20.0, 60.0]
failure_time_s = [0.3, 1.5]
failure_rho = [0.0, 0.2]
"""
N_RUNS = 2 * 2 * 2 * 2 * 6
FLOATS = (
    "rms_accel_mps2",
    "aw_rms_mps2",
    "crest_factor",  # ISO 2631-1 6.3 columns (sim.wk.iso2631_values)
    "mtvv_mps2",
    "vdv_mps175",
    "mtvv_aw_ratio",
    "vdv_aw_ratio",
    "peak_accel_mps2",
    "max_suspension_deflection_m",
    "max_normalized_tyre_load",
    "max_actuator_force_n",
    "rms_actuator_force_n",
)


@pytest.fixture(scope="module")
def client():
    with campaign.dask_client(workers=2) as c:
        assert len(c.nthreads()) == 2
        assert all(a.startswith("tcp://127.0.0.1:") for a in c.nthreads())
        yield c


@pytest.fixture()
def spec(tmp_path):
    p = tmp_path / "t.toml"
    p.write_text(SPEC)
    return load(str(p))


def _rows(out):
    return campaign.read_rows(out).to_pylist()


def test_rows_equal_single_runs_and_are_reproducible(client, spec, tmp_path):
    out = tmp_path / "c"
    res = campaign.run(spec, out, client, progress=False)
    assert (res.runs, res.done, res.new, res.interrupted) == (N_RUNS, N_RUNS, N_RUNS, False)
    rows = _rows(out)
    assert [r["run_id"] for r in rows] == list(range(N_RUNS))
    # the same rows as one process computing the batches itself (one worker, no Dask)
    ctrls = load_controllers(spec)
    local = []
    for a, b in spec.batches():
        cols = campaign.run_batch(spec, ctrls[spec.controllers[spec._index(a)[0]]], a, b)
        local += [dict(zip(cols, v, strict=True)) for v in zip(*cols.values(), strict=True)]
    assert local == rows
    # each row is `simulate` of its scenario: a sample over triggers, delays, roads, faults
    sample = rows[::7]
    assert len({r["transmitted"] for r in sample if r["controller"] == "paper"}) > 2
    for r in sample:
        sc = spec.scenario(spec.run_inputs(r["run_id"]))
        ref = run_summary(sc, r["controller"], simulate(sc, ctrls[r["controller"]]))
        for k in FLOATS:
            assert r[k] == pytest.approx(ref[k], rel=1e-9, abs=1e-300), k
        assert (r["sampled"], r["transmitted"]) == (ref["sampled"], ref["transmitted"])
        assert r["seed"] == ref["seed"] and r["fault"] == ref["fault"]


def test_resume_after_interrupt_and_killed_worker(client, spec, tmp_path):
    ref_out = tmp_path / "ref"
    campaign.run(spec, ref_out, client, progress=False)
    out = tmp_path / "c"
    seen = []

    def stop(i):  # Ctrl-C after the third finished batch
        seen.append(i)
        if len(seen) == 3:
            raise KeyboardInterrupt

    res = campaign.run(spec, out, client, progress=False, on_part=stop)
    assert res.interrupted and res.done == 30
    assert len(list((out / "rows").glob("*.parquet"))) == 3
    assert not list((out / "rows").glob("*.tmp"))
    with pytest.raises(Exception, match="--resume"):
        campaign.run(spec, out, client, progress=False)

    pids = client.run(os.getpid)
    killed = []

    def kill_one(i):  # after the first batch, a worker dies; Dask reruns its batch elsewhere
        if not killed:
            killed.append(i)
            os.kill(next(iter(pids.values())), signal.SIGKILL)

    res = campaign.run(spec, out, client, resume=True, progress=False, on_part=kill_one)
    assert not res.interrupted and res.new == N_RUNS - 30 and res.done == N_RUNS
    assert killed and _rows(out) == _rows(ref_out)
    client.wait_for_workers(2, timeout=60)  # the nanny restarted it


def test_cli_progress_summary_and_existing_scheduler(client, spec, tmp_path, capsys):
    out = tmp_path / "c"
    addr = client.scheduler.address
    rc = main(["sweep", spec.source, "--out", str(out), "--scheduler", addr, "--no-plots"])
    assert rc == 0
    cap = capsys.readouterr()
    assert f"{N_RUNS}/{N_RUNS}" in cap.err and "run/s" in cap.err
    assert "rms_accel_mps2" in cap.out and "worst RMS: run" in cap.out
    s = json.loads((out / "summary.json").read_text())
    assert s["runs"] == N_RUNS and set(s["controllers"]) == {"paper", "passive"}
    p = s["controllers"]["paper"]
    rows = [r for r in _rows(out) if r["controller"] == "paper"]
    rms = np.array([r["rms_accel_mps2"] for r in rows])
    assert p["rms_accel_mps2"]["median"] == pytest.approx(np.median(rms))
    assert p["rms_accel_mps2"]["worst"] == rms.max()
    assert p["worst_run"]["run_id"] == rows[int(np.argmax(rms))]["run_id"]
    # resuming a finished campaign computes nothing and prints the same table
    assert (
        main(
            [
                "sweep",
                spec.source,
                "--out",
                str(out),
                "--scheduler",
                addr,
                "--resume",
                "--no-plots",
                "--no-progress",
            ]
        )
        == 0
    )
    assert capsys.readouterr().out == cap.out


def test_plots(client, spec, tmp_path):
    out = tmp_path / "c"
    campaign.run(spec, out, client, progress=False)
    from can_hil.sweep import summary

    t = campaign.read_rows(out)
    s = summary.summarize(t, spec.source, spec.seed)
    paths = summary.plot(t, s, spec, out)
    assert [p.name for p in paths] == ["rms_accel.png", "packets.png", "worst_case.png"]
    assert all(p.stat().st_size > 1000 for p in paths)


@pytest.mark.parametrize(
    "edit, args, msg",
    [
        (lambda s: s.replace("seed = 5", "seed = 5\nbogus = 1"), [], "unknown keys ['bogus']"),
        (lambda s: s.replace('faults = ["paper", "abrupt"]', "faults = []"), [], "non-empty"),
        (lambda s: s.replace("[random]", "[randomm]"), [], "unknown tables"),
        (lambda s: s.replace("repetitions = 6", "repetitions = 0"), [], "repetitions"),
        (lambda s: s, ["--limit", "10"], "more than the limit of 10"),
        (lambda s: s, ["--scheduler", "tcp://127.0.0.1:9"], "cannot reach the Dask scheduler"),
        (lambda s: s.replace('"passive"]', '"nope.json"]'), [], "unknown controller"),
    ],
)
def test_bad_input_one_line_exit_2_nothing_written(tmp_path, capsys, edit, args, msg):
    p = tmp_path / "bad.toml"
    p.write_text(edit(SPEC))
    out = tmp_path / "out"
    assert main(["sweep", str(p), "--out", str(out), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("can-hil: error: ") and msg in err[-1], err
    assert not out.exists()


def test_full_vehicle_refused_at_spec_load(tmp_path, capsys):
    """The campaign runner is the batched quarter car: a [vehicle] table is refused, not
    silently run as quarter cars."""
    p = tmp_path / "full.toml"
    p.write_text(SPEC + '\n[vehicle]\nmodel = "full"\n')
    out = tmp_path / "out"
    assert main(["sweep", str(p), "--out", str(out)]) == 2
    io = capsys.readouterr()
    err = io.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("can-hil: error: "), err
    assert "[vehicle] table" in err[0] and "quarter-car only" in err[0]
    assert io.out == "" and not out.exists()


def test_resume_refuses_another_sweep(client, spec, tmp_path, capsys):
    out = tmp_path / "c"
    campaign.run(spec, out, client, progress=False)
    p = tmp_path / "other.toml"
    p.write_text(SPEC.replace("seed = 5", "seed = 6"))
    assert main(["sweep", str(p), "--out", str(out), "--resume"]) == 2
    assert "different sweep" in capsys.readouterr().err


def test_ctrl_c_keeps_finished_batches_then_resume(tmp_path):
    """A real SIGINT to `can-hil sweep`: exit 130, whole part files only, --resume finishes."""
    import subprocess
    import sys
    import time

    p = tmp_path / "t.toml"
    # 48 small batches: the campaign must still be running when the first part appears
    p.write_text(SPEC.replace("batch_size = 10", "batch_size = 2"))
    out = tmp_path / "c"
    cmd = [
        sys.executable,
        "-m",
        "can_hil.cli",
        "sweep",
        str(p),
        "--out",
        str(out),
        "--no-plots",
        "--workers",
        "1",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not list((out / "rows").glob("*.parquet")) and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "--resume" in err
    parts = list((out / "rows").glob("*.parquet"))
    assert 1 <= len(parts) < 48 and not list((out / "rows").glob("*.tmp"))
    rc = subprocess.run([*cmd, "--resume", "--no-progress"], capture_output=True, text=True)
    assert rc.returncode == 0, rc.stderr
    assert len(campaign.read_rows(out)) == N_RUNS
