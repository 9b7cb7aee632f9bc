"""The generated C control law (firmware_model/) against the Python DofcRuntime.

Tolerance.  The C step runs in float32 (eps32 = 1.19e-7), the Python model in
float64.  ``firmware.tolerance(real)`` bounds max|u_C - u_Py| relative to max|u|:

* coefficient rounding: the float32 tables change the y -> u impulse response
  by ``real.rounding_error`` (7.7e-8 for the paper controller in its modal
  basis; 0.52 in the file's own basis, which is why that basis is not used),
  doubled for the blend;
* arithmetic: each state row commits nk + 1 = 11 roundings of <= eps32/2 per
  step, uncorrelated between steps and forgotten with the slowest mode's time
  constant N = 5.9e3 steps (eig -0.17 +- 0.16j rad/s at 1 ms): a random walk,
  11 * 6e-8 * sqrt(5.9e3) = 5.0e-5.

So the force trajectories must agree to 5.1e-5 * max|u| (0.038 N of 760 N on
the bump).  Measured: 2.4e-6 (bump) and 1.7e-6 (random road) -- about 20x
inside the bound.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from can_hil import firmware as fw
from can_hil.cli import main as cli_main
from can_hil.control import controller as ctl
from can_hil.control import dofc, runtime
from can_hil.errors import InputError
from can_hil.model.scenario import load
from can_hil.sim.metrics import summary as metrics_summary
from can_hil.sim.simulate import simulate
from rt_verdict import check_exit

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "firmware_model"
DT = 0.001

needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not installed")


@pytest.fixture(scope="module")
def paper() -> ctl.Controller:
    return ctl.load("paper")


@pytest.fixture(scope="module")
def real(paper: ctl.Controller) -> fw.Realization:
    return fw.realize(paper, DT)


@pytest.fixture(scope="module")
def crt(paper: ctl.Controller, tmp_path_factory: pytest.TempPathFactory) -> fw.CDofcRuntime:
    if shutil.which("gcc") is None:
        pytest.skip("gcc not installed")
    return fw.CDofcRuntime(paper, DT, build_dir=tmp_path_factory.mktemp("so"))


def packets(act, sps: int) -> tuple[dict[int, int], dict[int, np.ndarray]]:
    """The simulator's deliveries: {arrival step: seq} and {seq: y(seq h)} (as test_simulate)."""
    arrival_step = np.rint(act.arrival_time / DT).astype(int)
    seq_at = {int(a): int(i) for a, i in zip(arrival_step, act.release_seq, strict=True)}
    y = {}
    for i in act.release_seq:
        k = int(i) * sps
        y[int(i)] = np.array([act.accel[k], act.deflection[k]])
    return seq_at, y


def drive(rt, n, seq_at, y, rho, safe_on=(), safe_off=()) -> np.ndarray:
    """Feed a runtime the same script; returns u (N) per step."""
    rt.reset()
    u = np.empty(n)
    for k in range(n):
        if k in safe_on:
            rt.enter_safe()
        if k in safe_off:
            rt.exit_safe()
        if k in seq_at:
            rt.on_sample(seq_at[k], y[seq_at[k]])
        u[k] = rt.step(rho[k])
    return u


# --- compile


@needs_gcc
def test_generated_c_compiles_strict_and_needs_no_libm(tmp_path, real):
    files = fw.render(real)
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    strict = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic"]
    extra = ["-Wdouble-promotion", "-Wconversion", "-Wshadow", "-Wstrict-prototypes"]
    extra += ["-Wmissing-prototypes", "-Wcast-qual", "-Wfloat-equal"]
    for src in ("dofc.c", "dofc_can.c"):
        subprocess.run(["gcc", *strict, *extra, "-c", src], cwd=tmp_path, check=True)
    subprocess.run(["gcc", *strict, "-c", "can_hil_frames.c"], cwd=tmp_path, check=True)
    subprocess.run(["gcc", *strict, "-c", "test_main.c"], cwd=tmp_path, check=True)
    if shutil.which("nm"):
        undef = subprocess.run(
            ["nm", "-u", "dofc.o"], cwd=tmp_path, capture_output=True, text=True, check=True
        ).stdout.split()
        assert undef == [], f"dofc.o needs external symbols (libc/libm): {undef}"
    text = files["dofc.c"] + files["dofc.h"]
    assert "malloc" not in text and "math.h" not in text and "double" not in text


# --- equivalence with the Python model


@pytest.mark.parametrize("scenario", ["bump", "random"])
def test_c_step_matches_python_model(scenario, paper, real, crt):
    """Same samples, sequence numbers and rho into both: forces agree to tolerance(real)."""
    sc = load(scenario)
    act = simulate(sc, paper)
    dd = dofc.discretize(paper, DT)
    seq_at, y = packets(act, dd.steps_per_sample)
    n = act.u.size
    py = runtime.DofcRuntime(dd)
    u_py = drive(py, n, seq_at, y, act.rho)
    u_c = drive(crt, n, seq_at, y, act.rho)
    assert np.allclose(u_py, act.u, rtol=1e-9, atol=1e-9)  # the model is the simulator's
    umax = float(np.max(np.abs(u_py)))
    err = float(np.max(np.abs(u_c - u_py)))
    tol = fw.tolerance(real)
    print(f"{scenario}: max|u| {umax:.3f} N, max err {err:.3e} N = {err / umax:.2e} x max|u|")
    assert tol < 1e-4  # float32 precision accumulated over the slow mode, not a loose bound
    assert err <= tol * umax
    assert err > 0.0  # it really is a float32 computation
    assert crt.missing_history == py.missing_history == 0
    assert crt.k == py.k == n
    # the state too: xt = T z
    assert np.max(np.abs(crt.xt - py.xt)) <= tol * max(np.max(np.abs(py.xt)), 1e-12) * 10


def closed_loop(sc, ctrl, rt):
    """The simulator with the runtime `rt` plugged in, as {"summary", "u", "accel"}."""
    res = simulate(sc, ctrl, runtime=rt)
    summ = metrics_summary(
        res.accel, res.deflection, res.tyre_load, res.uf, res.sampled, res.transmitted
    )
    return {"summary": summ, "u": res.u, "accel": res.accel, "missing_history": res.missing_history}


@needs_gcc
def test_closed_loop_summary_same_with_c_step(paper, real, crt):
    """The bump in closed loop (plant, trigger, delays) gives the same summary with the C step."""
    sc = load("bump")
    dd = dofc.discretize(paper, DT)
    ref = simulate(sc, paper)
    a = closed_loop(sc, paper, runtime.DofcRuntime(dd))
    assert np.allclose(a["u"], ref.u, rtol=1e-9, atol=1e-9)  # the loop is the simulator's
    b = closed_loop(sc, paper, crt)
    tol = fw.tolerance(real)
    assert np.max(np.abs(b["u"] - a["u"])) <= tol * np.max(np.abs(a["u"]))
    sa, sb = a["summary"], b["summary"]
    assert sa.keys() == sb.keys()
    for key, va in sa.items():
        vb = sb[key]
        if isinstance(va, float):
            assert abs(vb - va) <= tol * abs(va), key
        else:
            assert vb == va, key
    assert b["missing_history"] == 0


def test_safe_state_entry_and_exit_equivalent(paper, real, crt):
    """enter_safe/exit_safe (mid-sample and on a sampling instant), stale packet, reset."""
    sc = load("bump")
    act = simulate(sc, paper)
    dd = dofc.discretize(paper, DT)
    sps = dd.steps_per_sample
    seq_at, y = packets(act, sps)
    # a stale packet older than the ring exercises the missing-history rule
    stale = 7000
    seq_at[stale] = stale // sps - 70
    y[seq_at[stale]] = np.array([0.3, -0.002])
    n = act.u.size
    on, off = (1500, 4000), (2207, 4400)  # 2207: mid-sample exit, 4400: on a sampling instant
    py = runtime.DofcRuntime(dd)
    u_py = drive(py, n, seq_at, y, act.rho, on, off)
    u_c = drive(crt, n, seq_at, y, act.rho, on, off)
    tol = fw.tolerance(real)
    assert np.max(np.abs(u_c - u_py)) <= tol * np.max(np.abs(u_py))
    for a, b in zip(on, off, strict=True):
        assert np.all(u_c[a:b] == 0.0) and np.all(u_py[a:b] == 0.0)
        # after the restart nothing until the next delivered sample
        first = min(k for k in seq_at if k >= b)
        assert np.all(u_c[b : first + 1] == 0.0) and np.all(u_py[b : first + 1] == 0.0)
    assert py.missing_history > 0
    assert crt.missing_history == py.missing_history
    assert crt.start_sample == py.start_sample == -(-off[1] // sps)
    assert crt.k == py.k and crt.i_k == py.i_k and crt.safe == py.safe is False
    # entering safe and stepping keeps the clock running, reset() restarts it
    crt.enter_safe()
    py.enter_safe()
    assert crt.step(1.0) == py.step(1.0) == 0.0 and crt.safe and py.safe
    crt.reset()
    py.reset()
    assert crt.k == py.k == 0 and crt.missing_history == 0 and crt.i_k is None
    assert np.all(crt.xt == 0.0)


def test_rho_clipping_and_vertex_order(paper, real, crt):
    """rho outside the bounds is clipped; a file with swapped vertices gives the same u."""
    dd = dofc.discretize(paper, DT)
    rng = np.random.default_rng(3)
    n = 1200
    rho = rng.uniform(-0.5, 1.6, n)
    seq_at = {k: k // 20 for k in range(15, n, 20)}
    y = {i: rng.normal(size=2) * [2.0, 0.01] for i in seq_at.values()}
    u_py = drive(runtime.DofcRuntime(dd), n, seq_at, y, rho)
    u_c = drive(crt, n, seq_at, y, rho)
    tol = fw.tolerance(real)
    assert np.max(np.abs(u_c - u_py)) <= tol * np.max(np.abs(u_py))
    d = paper.to_dict()
    d["vertices"] = d["vertices"][::-1]
    swapped = ctl.from_dict(d, "swapped")
    rs = fw.realize(swapped, DT)
    assert rs.high_vertex == 1 and real.high_vertex == 0
    if shutil.which("gcc"):
        u_s = drive(fw.CDofcRuntime(swapped, DT), n, seq_at, y, rho)
        assert np.max(np.abs(u_s - u_py)) <= tol * np.max(np.abs(u_py))


@needs_gcc
def test_one_vertex_controller(paper):
    """A non-fault-tolerant (one-vertex) controller: no blend, gains independent of rho."""
    d = paper.to_dict()
    d["name"] = "nft"
    d["vertices"] = d["vertices"][:1]
    c = ctl.from_dict(d, "nft")
    real = fw.realize(c, DT)
    assert fw.flops_per_step(real)["total"] == 2 * 4 + 2 * 4 * 10 + 4
    rt = fw.CDofcRuntime(c, DT)
    n = 3000
    seq_at = {k: k // 20 for k in range(12, n, 20)}
    y = {i: np.array([np.sin(0.3 * i), 0.01 * np.cos(0.2 * i)]) for i in seq_at.values()}
    rho = np.linspace(0.0, 1.2, n)
    u_py = drive(runtime.DofcRuntime(dofc.discretize(c, DT)), n, seq_at, y, rho)
    u_c = drive(rt, n, seq_at, y, rho)
    assert np.max(np.abs(u_c - u_py)) <= fw.tolerance(real) * np.max(np.abs(u_py))


# --- refusals


def _scaled(paper, **factors) -> ctl.Controller:
    d = paper.to_dict()
    for v in d["vertices"]:
        for k, f in factors.items():
            v[k] = (np.array(v[k]) * f).tolist()
    return ctl.from_dict(d, "scaled")


def test_bad_input_refused(paper):
    with pytest.raises(InputError, match="does not divide h"):
        fw.realize(paper, 0.003)
    with pytest.raises(InputError, match="too coarse for the controller's fastest mode"):
        fw.realize(paper, 0.010)  # dt |eig| = 0.544 > 0.5
    assert fw.realize(paper, 0.005).fastest_mode == pytest.approx(0.272, abs=1e-3)
    with pytest.raises(InputError, match="overflow float32"):
        fw.realize(_scaled(paper, Cf=1e31), DT)
    with pytest.raises(InputError, match="lose precision in float32"):
        fw.realize(_scaled(paper, Df=1e-43), DT)  # float32 subnormals: ~3 significant bits
    with pytest.raises(InputError, match=r"lose precision in float32.*original 5\.2\de-01"):
        fw.realize(paper, DT, basis="original")  # why the modal basis is needed
    with pytest.raises(InputError, match="passive controller"):
        fw.realize(None, DT)
    with pytest.raises(InputError, match="power of two"):
        fw.realize(paper, DT, history=48)
    with pytest.raises(InputError, match="too short for delays"):
        fw.realize(paper, DT, history=4)  # tau_M = 50 ms needs ceil(2.5) + 2 = 5 samples
    with pytest.raises(InputError, match="C identifier"):
        fw.render(fw.realize(paper, DT), name="Bad-Name")


def test_float32_pole_leaving_unit_circle_refused(paper):
    """Delayed-state loop Ad + Bd at 1 - 1e-9: float32 rounding pushes it onto the circle."""
    d = paper.to_dict()
    for v in d["vertices"]:
        v["Af"] = (-47.0 * np.eye(4)).tolist()
        v["Bf"] = ((47.0 - 1e-6) * np.eye(4)).tolist()
    c = ctl.from_dict(d, "marginal")
    with pytest.raises(InputError, match="leaves the unit circle"):
        fw.realize(c, DT)


def test_paper_realization_numbers(real):
    assert real.basis == "modal"
    assert real.rounding_error < 1e-6 < 0.1 < real.rounding_errors["original"]
    assert real.fastest_mode == pytest.approx(1e-3 * abs(-9.240461 + 53.637775j), rel=1e-4)
    assert 5000 < real.slow_steps < 7000
    for k, v in real.poles.items():
        assert v < 1.0, k
    assert fw.flops_per_step(real)["total"] == 227
    assert fw.footprint(real) == {"state_bytes": 1336, "constant_bytes": 352, "total_bytes": 1688}


@needs_gcc
def test_footprint_from_sizeof_matches_layout(real, crt):
    assert crt.footprint() == fw.footprint(real)


# --- frames (cantools code from the DBC)


@needs_gcc
def test_delivered_frame_through_generated_cantools_code(crt):
    from can_hil.can import frames, sequence

    crt.reset()
    for _ in range(12345):
        crt.step(0.7)
    ref = crt.k // crt.sps
    for seq in (600, 617, 16384 + 600, 100):
        for counter in range(16):
            accel, defl = 1.2345 * (-1) ** counter, -0.0123 + 1e-6 * counter
            m = frames.encode_sensor_sample(seq, accel, defl, counter, delivered=True)
            assert crt.on_delivered_frame(m.data) == 0
            dec = frames.decode(m)
            assert crt.i_k == sequence.unwrap_seq(seq % frames.SEQ_MODULUS, ref)
            expect = np.array([dec["BodyAccel"], dec["SuspDefl"]], dtype=np.float32)
            assert np.allclose(crt.yt, expect, rtol=2e-7, atol=0)
            bad = bytearray(m.data)
            bad[4] ^= 0x20
            assert crt.on_delivered_frame(bytes(bad)) == -1000  # E2E CRC
            assert crt.on_delivered_frame(bytes(m.data[:5])) < 0  # short payload
    for raw, reference in [(0, 0), (5, 16380), (16380, 5), (8191, 0), (8192, 0), (8193, 0)]:
        assert crt.unwrap_seq(raw, reference) == sequence.unwrap_seq(raw, reference)
    for raw, reference in [(3, 100000), (16000, 100), (100, 16000), (8192, 8192)]:
        assert crt.unwrap_seq(raw, reference) == sequence.unwrap_seq(raw, reference)


# --- the committed firmware_model/


def test_firmware_model_up_to_date(tmp_path):
    """firmware_model/ holds exactly what the generator writes for paper at 1 ms."""
    import cantools

    paths = fw.generate(ctl.load("paper"), DT, tmp_path)
    stale = []
    for p in paths:
        committed = MODEL / p.name
        if not committed.is_file():
            stale.append(f"{p.name} missing")
            continue
        old = committed.read_text()
        if (
            p.name.startswith("can_hil_frames")
            and f"cantools version {cantools.__version__} " not in old
        ):
            continue  # another cantools version formats differently: not a staleness signal
        if old != p.read_text():
            stale.append(p.name)
    assert not stale, (
        f"firmware_model/ is stale ({', '.join(stale)}): "
        "run `can-hil firmware paper --out firmware_model`"
    )
    assert (MODEL / "README.md").is_file()


@needs_gcc
@pytest.mark.skipif(shutil.which("make") is None, reason="make not installed")
def test_firmware_model_make_test(tmp_path):
    """`make` and `make test` work in (a copy of) firmware_model/."""
    d = tmp_path / "fm"
    shutil.copytree(MODEL, d)
    subprocess.run(["make", "-s", "clean"], cwd=d, check=True, capture_output=True)
    subprocess.run(["make", "-s"], cwd=d, check=True, capture_output=True)
    assert (d / "libdofc.a").is_file()
    r = subprocess.run(["make", "-s", "test"], cwd=d, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "PASS" in r.stdout and "missing history: " in r.stdout


# --- runtime selection and CLI


@needs_gcc
def test_make_runtime_backends(paper):
    a = fw.make_runtime(paper, DT, "numpy")
    b = fw.make_runtime(paper, DT, "c")
    assert isinstance(a, runtime.DofcRuntime) and isinstance(b, fw.CDofcRuntime)
    for rt in (a, b):
        rt.on_sample(0, np.array([1.0, 0.01]))
        rt.step(1.0)
        assert rt.k == 1 and rt.missing_history == 0
    with pytest.raises(InputError):
        fw.make_runtime(paper, DT, "fortran")


def test_cli_firmware(tmp_path, capsys):
    out = tmp_path / "fw"
    assert cli_main(["firmware", "paper", "--out", str(out), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["flops_per_step"]["total"] == 227
    assert r["footprint"]["state_bytes"] == 1336 and r["footprint"]["constant_bytes"] == 352
    assert r["basis"] == "modal" and (out / "dofc.c").is_file() and (out / "Makefile").is_file()
    assert cli_main(["firmware", "paper", "--out", str(out), "--no-compile"]) == 0
    text = capsys.readouterr().out
    assert "227 flops" in text and "state 1336 B" in text and "constants 352 B" in text
    for argv, msg in (
        (["--step", "0.003"], "does not divide h"),
        (["--step", "0.01"], "fastest mode"),
        (["--history", "48"], "power of two"),
    ):
        assert cli_main(["firmware", "paper", "--out", str(out), *argv]) == 2
        assert msg in capsys.readouterr().err
    assert cli_main(["firmware", "passive", "--out", str(out)]) == 2
    assert "passive" in capsys.readouterr().err


def test_cli_entry_point_registered():
    r = subprocess.run(
        [sys.executable, "-m", "can_hil.cli", "firmware", "--help"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "--out" in r.stdout and "--step" in r.stdout


def test_random_road_short_equivalence_with_other_seed(paper, real, crt):
    """A second random road (other seed): same agreement."""
    sc = replace(load("random"), seed=11, duration_s=4.0)
    sc = replace(sc, road=replace(sc.road, seed=11))
    act = simulate(sc, paper)
    dd = dofc.discretize(paper, DT)
    seq_at, y = packets(act, dd.steps_per_sample)
    u_py = drive(runtime.DofcRuntime(dd), act.u.size, seq_at, y, act.rho)
    u_c = drive(crt, act.u.size, seq_at, y, act.rho)
    assert np.max(np.abs(u_c - u_py)) <= fw.tolerance(real) * np.max(np.abs(u_py))


# --- the emulated bump (ECU processes on a CAN bus) with the C step


@pytest.mark.netns
@pytest.mark.slow
@needs_gcc
@pytest.mark.skipif(os.geteuid() != 0, reason="needs root for a private network namespace")
def test_emulated_bump_with_c_step_replays_on_python_model(tmp_path, paper, real):
    """`can-hil run --law c`: the actuator's logged force equals the numpy model fed the same
    bus frames (decoded by can_hil.frames), rho and safe-state transitions, to tolerance(real);
    and the C runtime fed the raw frame bytes through the generated cantools code reproduces it.
    """
    import can

    from can_hil.can import buslog, frames

    env = {**os.environ, "CAN_INTERFACE": "udp_multicast", "CAN_CHANNEL": "239.74.163.2"}
    out = tmp_path / "run"
    p = subprocess.run(
        [sys.executable, "-m", "can_hil.cli", "run", "--scenario", "bump", "--controller"]
        + ["paper", "--out", str(out), "--law", "c", "--quiet", "--json", "--clock", "virtual"],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    summary = json.loads(p.stdout)
    # exit 3: not in real time; the replay below does not depend on the host's timing
    check_exit(p.returncode, summary)
    assert summary["actuator"]["law"] == "c" and summary["actuator"]["missing_history"] == 0
    # in virtual time the offline replay with the C step (the run's law) equals the run
    assert abs(summary["rms_vs_replay_percent"]) < 1e-7, summary["replay"]
    act = np.load(out / "actuator.npz")
    u_log, rho, mode = act["u"], act["rho_meas"], act["mode"]
    at = {int(k): int(s) for s, k, _ in act["accepted"]}
    data = {seq: d for _, seq, d in buslog.read(out / "bus.log").delivered}
    assert len(at) > 10 and all(s in data for s in at.values())
    py = runtime.DofcRuntime(dofc.discretize(paper, DT))
    crt = fw.CDofcRuntime(paper, DT)
    u_py, u_c = np.empty(u_log.size), np.empty(u_log.size)
    for k in range(u_log.size):
        prev = mode[k - 1] if k else 0
        for rt in (py, crt):
            if mode[k] and not prev:
                rt.enter_safe()
            if prev and not mode[k]:
                rt.exit_safe()
        if k in at:
            seq = at[k]
            msg = can.Message(
                arbitration_id=frames.ID_SENSOR_SAMPLE_DELIVERED,
                is_extended_id=False,
                data=data[seq],
            )
            m = frames.decode(msg)
            assert m.ok, m.error
            py.on_sample(seq, np.array([float(m["BodyAccel"]), float(m["SuspDefl"])]))
            assert crt.on_delivered_frame(data[seq]) == 0 and crt.i_k == seq
        u_py[k] = py.step(rho[k])
        u_c[k] = crt.step(rho[k])
    tol = fw.tolerance(real) * np.max(np.abs(u_log))
    assert np.max(np.abs(u_py - u_log)) <= tol
    assert np.max(np.abs(u_c - u_log)) <= tol


def test_name_prefix_renames_files_and_symbols(real):
    files = fw.render(real, name="susp", frames=False)
    assert set(files) == {
        "susp_params.h",
        "susp.h",
        "susp.c",
        "susp_reference.h",
        "test_main.c",
        "Makefile",
    }
    assert "float susp_step(susp_t *s, float rho_measured);" in files["susp.h"]
    assert not any("dofc" in t or "DOFC" in t for t in files.values())


# --- the generated text does not depend on the machine's BLAS


def _last_bits(rng: np.random.Generator):
    """f -> f with every float result moved by up to 4 ulps (another BLAS/LAPACK kernel)."""

    def wrap(f):
        def g(*args, **kwargs):
            out = f(*args, **kwargs)
            if isinstance(out, tuple):
                return tuple(_jiggle(o, rng) for o in out)
            return _jiggle(out, rng)

        return g

    return wrap


def _jiggle(x, rng):
    a = np.asarray(x)
    if not np.issubdtype(a.dtype, np.inexact):
        return x
    y = a * (1.0 + rng.integers(-4, 5, size=a.shape) * np.finfo(np.float64).eps)
    return y.item() if a.ndim == 0 else y.astype(a.dtype)


def test_generated_text_does_not_depend_on_blas_last_bits(monkeypatch):
    """Every float64 linear-algebra result the generator could see (expm, eig, eigvals, inv,
    cond, tensordot, the impulse-response error) moved by up to 4 ulps, as another BLAS or
    LAPACK kernel would: the C text is unchanged, character for character.  The printed
    matrices come from software arithmetic (firmware/exact.py), the reference from
    math.fsum; only the 3-digit rounding error and tolerance see float64 linear algebra."""
    import importlib

    import scipy.linalg

    rz = importlib.import_module("can_hil.firmware.realize")

    paper = ctl.load("paper")
    base_real = fw.realize(paper, DT)
    base = fw.render(base_real)
    wrap = _last_bits(np.random.default_rng(7))
    for mod, names in (
        (np.linalg, ("eig", "eigvals", "inv", "cond", "solve")),
        (np, ("tensordot",)),
        (scipy.linalg, ("expm",)),
        (rz, ("_impulse_error", "_radius")),
    ):
        for n in names:
            monkeypatch.setattr(mod, n, wrap(getattr(mod, n)))
    monkeypatch.setattr(runtime.DofcRuntime, "_matvec", staticmethod(wrap(np.dot)))
    jiggled = fw.realize(paper, DT)
    assert jiggled.rounding_error != base_real.rounding_error  # the noise is on
    other = fw.render(jiggled)
    assert other.keys() == base.keys()
    for name, text in base.items():
        assert other[name] == text, name
    # the test can fail: the same noise on the exact values (what float64 linear algebra
    # would leave in them) changes the tables' float32 digits
    from can_hil.firmware import exact

    monkeypatch.setattr(exact, "to_float", wrap(exact.to_float))
    assert fw.render(fw.realize(paper, DT))["dofc_params.h"] != base["dofc_params.h"]


def test_generated_text_is_that_of_the_exact_values(monkeypatch):
    """At 70 digits instead of 50 the text is the same: what is printed is the rounding of
    the mathematically defined matrices, not of the working precision's last digits."""
    from can_hil.firmware import exact

    paper = ctl.load("paper")
    base = fw.render(fw.realize(paper, DT), frames=False)
    monkeypatch.setattr(exact, "DPS", 70)
    assert fw.render(fw.realize(paper, DT), frames=False) == base


def test_deterministic_reference_is_the_python_model(paper, real):
    """The reference's FsumRuntime (exact discretization, correctly rounded sums) gives the
    numpy DofcRuntime's force on the bump to 1e-8 x max|u|: measured 6.0e-7 N of 760 N
    (8e-10), the 3e-16 relative difference of scipy's expm grown through the slow,
    non-normal modes; 1e-8 is still 5000x inside the C tolerance (5e-5)."""
    from can_hil.firmware.reference import FsumRuntime

    sc = load("bump")
    act = simulate(sc, paper)
    dd = dofc.discretize(paper, DT)
    seq_at, y = packets(act, dd.steps_per_sample)
    n = act.u.size
    u_np = drive(runtime.DofcRuntime(dd), n, seq_at, y, act.rho)
    u_fs = drive(FsumRuntime(real.dd), n, seq_at, y, act.rho)
    err = float(np.max(np.abs(u_fs - u_np)))
    print(f"FsumRuntime vs DofcRuntime: max err {err:.2e} N of max|u| {np.max(np.abs(u_np)):.1f} N")
    assert err <= 1e-8 * float(np.max(np.abs(u_np)))
