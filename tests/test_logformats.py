"""can/logfile.py: `can-hil dump` and `can-hil busload` read python-can's log formats by
suffix; a candump log converted to ASC, BLF and TRC reads back as the same frames and load;
a corrupt log is one error line and exit 2."""

import gzip
import re

import can
import pytest

from can_hil.can import buslog, logfile, secoc, secured
from can_hil.can import frames as fr
from can_hil.cli import main
from can_hil.commands import run as run_cmd
from can_hil.errors import InputError

T_START = 1_700_000_000.25  # s, log time of the RunControl START frame


def _messages(fd: bool = False) -> list[can.Message]:
    """2 s of a run's traffic: START, samples every 20 ms (delivered 23.4567 ms later),
    heartbeats every 100 ms, actuator status every 10 ms; fd: the data path as SecOC
    CAN FD frames."""
    out = []

    def at(t: float, m: can.Message) -> None:
        m.timestamp = round(t, 6)
        m.channel = "vcan0"
        out.append(m)

    at(T_START, fr.encode_run_control(0, fr.RunState.START, 7, 0.0))
    t0 = T_START + fr.LEAD_S
    sender = secoc.Sender(secoc.TEST_KEY)
    for i in range(100):
        s = fr.encode_sensor_sample(i, 0.01 * (i % 17) - 0.05, 1e-4 * (i % 11), i % 16)
        d = fr.as_delivered(s)
        if fd:
            s, d = secured.secure(s, sender), secured.secure(d, sender)
        at(t0 + 0.02 * i + 0.000137, s)
        at(t0 + 0.02 * i + 0.0234567, d)
        if i % 5 == 0:
            at(t0 + 0.02 * i + 0.0011, fr.encode_sensor_alive(i // 5 % 16, i, i, i + 1))
    for k in range(200):
        at(t0 + 0.01 * k + 0.0003, fr.encode_actuator_status(k % 16, 10.0 * (k % 7), 9.0, 1.0, 0))
    out.sort(key=lambda m: m.timestamp)
    return out


def _candump(path, msgs) -> None:
    with open(path, "w") as fh:
        w = can.CanutilsLogWriter(fh, channel="vcan0")
        for m in msgs:
            w.on_message_received(m)
        w.stop()


def _same_log(a: buslog.BusLog, b: buslog.BusLog) -> None:
    assert len(a.frames) == len(b.frames) > 0
    ta, tb = a.frames[0][0], b.frames[0][0]
    for (t1, m1, d1), (t2, m2, d2) in zip(a.frames, b.frames, strict=True):
        assert (m1.arbitration_id, bytes(m1.data), m1.is_fd) == (
            m2.arbitration_id,
            bytes(m2.data),
            m2.is_fd,
        )
        assert (d1.name, d1.ok, d1.signals) == (d2.name, d2.ok, d2.signals)
        assert abs((t1 - ta) - (t2 - tb)) < 2e-6  # s: intervals to the microsecond
    assert abs((a.t0 - ta) - (b.t0 - tb)) < 2e-6
    assert [(q, x) for _, q, x in a.released] == [(q, x) for _, q, x in b.released]
    assert [(q, x) for _, q, x in a.delivered] == [(q, x) for _, q, x in b.delivered]


def _cli(capsys, args):
    rc = main(args)
    out, err = capsys.readouterr()
    return rc, out, err


_NUM = re.compile(r"(delay|inter-event) (-?[0-9.]+) ms")


def _dump_lines(out: str) -> list[tuple[str, list[float]]]:
    """Each dump line without its timestamp head; the delays / inter-event times apart."""
    rows = []
    for line in out.splitlines():
        body = line.split(") ", 1)[1]
        rows.append((_NUM.sub(r"\1 X ms", body), [float(v) for _, v in _NUM.findall(body)]))
    return rows


@pytest.mark.parametrize("fmt", ["asc", "blf", "trc"])
def test_converted_log_reads_back_the_same(tmp_path, capsys, fmt):
    src = tmp_path / "bus.log"
    _candump(src, _messages())
    dst = tmp_path / f"bus.{fmt}"
    n = logfile.convert(src, dst)
    ref = buslog.read(src)
    assert n == len(ref.frames) == 421
    _same_log(ref, buslog.read(dst))
    # busload: the same frames per second and load
    rc, o1, _ = _cli(capsys, ["busload", "--json", str(src)])
    rc2, o2, _ = _cli(capsys, ["busload", "--json", str(dst)])
    assert rc == rc2 == 0
    import json

    b1, b2 = json.loads(o1), json.loads(o2)
    assert b1["frames"] == b2["frames"] and b1["released_samples"] == b2["released_samples"] == 100
    assert b2["span_s"] == pytest.approx(b1["span_s"], abs=2e-6)
    assert b2["total_bus_load_percent"] == pytest.approx(b1["total_bus_load_percent"], rel=1e-5)
    assert b2["frames_per_s"].keys() == b1["frames_per_s"].keys()
    # dump: line by line the same decoded frames, delays to the microsecond
    rc, d1, _ = _cli(capsys, ["dump", str(src)])
    rc2, d2, _ = _cli(capsys, ["dump", str(dst)])
    assert rc == rc2 == 0
    l1, l2 = _dump_lines(d1), _dump_lines(d2)
    assert [t for t, _ in l1] == [t for t, _ in l2] and len(l1) == 421
    for (_, v1), (_, v2) in zip(l1, l2, strict=True):
        assert v1 == pytest.approx(v2, abs=0.0101)  # ms, printed to 0.01 ms
    assert "delay 23.46 ms" in d2


@pytest.mark.parametrize("fmt", ["asc", "blf"])
def test_can_fd_secoc_frames_convert(tmp_path, fmt):
    src = tmp_path / "bus.log"
    _candump(src, _messages(fd=True))
    dst = tmp_path / f"bus.{fmt}"
    logfile.convert(src, dst)
    a, b = buslog.read(src), buslog.read(dst)
    assert sum(m.is_fd for _, m, _ in a.frames) == 200
    _same_log(a, b)


def test_trc_refuses_can_fd(tmp_path):
    src = tmp_path / "bus.log"
    _candump(src, _messages(fd=True))
    with pytest.raises(InputError, match="CAN FD"):
        logfile.convert(src, tmp_path / "bus.trc")
    assert not (tmp_path / "bus.trc").exists()


def test_gzip_logs(tmp_path):
    src = tmp_path / "bus.log"
    _candump(src, _messages())
    gz = tmp_path / "bus.log.gz"
    gz.write_bytes(gzip.compress(src.read_bytes()))
    _same_log(buslog.read(src), buslog.read(gz))
    blf = tmp_path / "bus.blf"
    logfile.convert(src, blf)
    blf_gz = tmp_path / "bus.blf.gz"
    blf_gz.write_bytes(gzip.compress(blf.read_bytes()))
    _same_log(buslog.read(src), buslog.read(blf_gz))
    bad = tmp_path / "bad.log.gz"
    bad.write_bytes(gzip.compress(b"(1.0) vcan0 081#0102\n(1.1) vcan0 081#XY\n"))
    with pytest.raises(InputError, match=r"bad.log.gz:2: "):
        buslog.read(bad)


def _one_error_line(err: str) -> str:
    lines = [s for s in err.strip().splitlines() if s]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith("can-hil: error: ")
    return lines[0]


def _corrupt(tmp_path, fmt: str):
    src = tmp_path / "bus.log"
    _candump(src, _messages())
    good = tmp_path / f"good.{fmt}"
    logfile.convert(src, good)
    raw = good.read_bytes()
    if fmt == "blf":  # cut inside the first container of messages
        return raw[: len(raw) // 2]
    lines = raw.decode().splitlines(keepends=True)
    if fmt == "asc":
        return b"\xff\xfe not an ASC file\n"
    i = next(k for k, s in enumerate(lines) if not s.startswith(";")) + 5
    lines[i] = "   12)   notanumber  DT 0081 Rx 8  01 02 03\n"  # trc: the 6th record
    return "".join(lines).encode()


@pytest.mark.parametrize("cmd", ["dump", "busload"])
@pytest.mark.parametrize("fmt", ["asc", "blf", "trc", "csv"])
def test_corrupt_log_is_one_line(tmp_path, capsys, cmd, fmt):
    f = tmp_path / f"bad.{fmt}"
    if fmt == "csv":
        f.write_text("timestamp,arbitration_id,extended,remote,error,dlc,data\n1.0,0x81,0,0\n")
    else:
        f.write_bytes(_corrupt(tmp_path, fmt))
    rc, _, err = _cli(capsys, [cmd, str(f)])
    line = _one_error_line(err)
    assert rc == 2 and str(f) in line and "not a valid" in line
    if fmt == "trc":
        assert "record 6" in line
    if fmt == "csv":
        assert "record 1 " in line


def test_candump_errors_keep_the_line_number(tmp_path, capsys):
    f = tmp_path / "x.log"
    f.write_text("(1700000000.000000) vcan0 090#0102030405060708\n(1.0) vcan0 081#0102XYZ\n")
    rc, _, err = _cli(capsys, ["busload", str(f)])
    assert rc == 2 and f"{f}:2:" in _one_error_line(err)


def test_mf4_without_asammdf_is_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(logfile, "_have_asammdf", lambda: False)
    f = tmp_path / "x.mf4"
    f.write_bytes(b"\x00" * 64)
    rc, _, err = _cli(capsys, ["dump", str(f)])
    assert rc == 2 and "asammdf" in _one_error_line(err)


def test_run_log_copy(tmp_path):
    """`can-hil run --log-format asc`: bus.log copied once the run has ended."""
    _candump(tmp_path / "bus.log", _messages())
    assert run_cmd._log_copy(tmp_path, "candump") is None
    d = run_cmd._log_copy(tmp_path, "asc")
    assert d == {"file": "bus.asc", "format": "Vector ASC", "frames": 421, "from": "bus.log"}
    _same_log(buslog.read(tmp_path / "bus.log"), buslog.read(tmp_path / "bus.asc"))


def test_run_refuses_trc_with_secoc(capsys):
    rc, _, err = _cli(capsys, ["run", "--secoc", "--secoc-test-key", "--log-format", "trc"])
    assert rc == 2 and "CAN FD" in _one_error_line(err)
