"""The CAN bus model: frame lengths, arbitration, background load, response-time analysis."""

from __future__ import annotations

import numpy as np
import pytest

from can_hil.can import busmodel as bm
from can_hil.can.rta import Stream, response_time
from can_hil.control.busdelay import CanBusDelay
from can_hil.errors import InputError
from can_hil.model import scenario
from can_hil.model.network import CanBusConfig

T = bm.BusTiming(500e3, 2e6)


def _polymod(bits: list[int]) -> int:
    """CRC-15 as the remainder of M(x) x^15 / G(x), by long division (not a shift register)."""
    m = int("".join(map(str, bits)), 2) << 15
    g = 0x4599 | 1 << 15
    while m.bit_length() >= 16:
        m ^= g << (m.bit_length() - 16)
    return m


def test_crc15_is_the_polynomial_remainder():
    rng = np.random.default_rng(1)
    for n in (1, 19, 27, 83, 98):
        bits = [int(b) for b in rng.integers(0, 2, size=n)]
        bits[0] = 1  # a leading 1 keeps the integer's length
        assert bm.crc15(bits) == _polymod(bits)


def test_classic_frame_hand_computed():
    # ID 0x080, DLC 1, data 0x00.  SOF..data (27 bits):
    #   0 00010000000 000 0001 00000000
    # CRC-15 by long division: 0x4398 = 100001110011000, so SOF..CRC (42 bits) stuffed:
    #   0000100000[1]00000[1]000100000[1]000100001110011000   -> 3 stuff bits
    # + CRC delimiter, ACK, ACK delimiter, EOF 7 (10) + IFS 3  = 42 + 3 + 13 = 58 bits
    head = [0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0]
    assert _polymod(head) == 0x4398
    b = bm.frame_bits(0x080, b"\x00")
    assert (b.nominal, b.data, b.stuff) == (58, 0, 3)
    assert b.time_s(T) == pytest.approx(58 / 500e3)
    # 29-bit ID 0x0000080 with the same byte: SOF, ID-A 0 (eleven 0s), SRR 1, IDE 1, ID-B
    # 000000000010000000, RTR r1 r0 000, DLC 0001, 00000000 = 47 bits, then the CRC
    ext = bm.frame_bits(0x080, b"\x00", extended=True)
    bits = [0] * 12 + [1, 1] + [0] * 10 + [1] + [0] * 7 + [0, 0, 0, 0, 0, 0, 1] + [0] * 8
    region = bits + [int(c) for c in format(_polymod(bits), "015b")]
    assert ext.nominal == len(region) + ext.stuff + 13
    assert ext.stuff == _stuff_by_hand("".join(map(str, region)))


def _stuff_by_hand(s: str) -> int:
    """Stuff bits by rewriting the string: after 5 equal bits insert the complement."""
    out, i = s, 0
    n = 0
    while i <= len(out) - 5:
        w = out[i : i + 5]
        if w in ("00000", "11111"):
            out = out[: i + 5] + ("1" if w[0] == "0" else "0") + out[i + 5 :]
            n += 1
            i += 5  # the inserted bit starts the next window
        else:
            i += 1
    return n


def test_stuffing_counts_its_own_bits_in_the_next_run():
    # 10 zeros: 00000[1]00000[1] -> 2; the stuff bit starts a run: 0000011110 -> 00000[1]1111[0]0
    assert bm.stuff_bits([0] * 10) == 2
    assert bm.stuff_bits([0, 0, 0, 0, 0, 1, 1, 1, 1, 0]) == 2
    assert bm.stuff_bits([0] * 5, after_last=False) == 0


@pytest.mark.parametrize("n, crc, fixed", [(8, 17, 6), (12, 17, 6), (16, 17, 6), (20, 21, 7)])
def test_fd_lengths_hand_computed(n, crc, fixed):
    # ID 0x080, BRS, payload 0x55...: SOF 0, ID 00010000000, RRS 0, IDE 0, FDF 1, res 0, BRS 1
    # = 17 bits with one stuff bit (the run of nine 0s: ID tail + RRS + IDE); ESI 0 + DLC
    # (1000, 1001, 1010, 1011) + 0101... has no run of 5.  Nominal: 17 + 1 + 10 + IFS 3 = 31.
    # Data phase: ESI 1 + DLC 4 + 8n + stuff count 4 + CRC + fixed stuff bits (6 | 7).
    b = bm.frame_bits(0x080, b"\x55" * n, fd=True, brs=True)
    assert b.nominal == 31
    assert b.data == 1 + 4 + 8 * n + 4 + crc + fixed
    assert b.stuff == 1 + fixed
    assert b.time_s(T) == pytest.approx(31 / 500e3 + b.data / 2e6)
    nb = bm.frame_bits(0x080, b"\x55" * n, fd=True, brs=False)  # all at the nominal rate
    assert (nb.nominal, nb.data) == (31 + b.data, 0)


def test_exact_lengths_lie_between_best_and_worst_case():
    rng = np.random.default_rng(7)
    for _ in range(400):
        ext = bool(rng.integers(0, 2))
        fd = bool(rng.integers(0, 2))
        n = int(rng.choice(bm.FD_LENGTHS)) if fd else int(rng.integers(0, 9))
        fid = int(rng.integers(0, 1 << (29 if ext else 11)))
        data = bytes(rng.integers(0, 256, size=n).tolist())
        b = bm.frame_bits(fid, data, extended=ext, fd=fd, brs=fd)
        w = bm.worst_case_bits(n, extended=ext, fd=fd, brs=fd)
        lo = bm.best_case_bits(n, extended=ext, fd=fd, brs=fd)
        assert lo.time_s(T) <= b.time_s(T) <= w.time_s(T)
    assert bm.worst_case_bits(8).total == 135  # Davis et al. 2007: 135 bits for 8 bytes
    assert bm.worst_case_bits(8, extended=True).total == 160


def _f(fid: int, t: float, dur: float = 100e-6, **kw) -> bm.Frame:
    return bm.Frame(fid, t, dur, dur - 6e-6, **kw)


def test_lowest_identifier_wins_among_frames_queued_together():
    bus = bm.CanBus()
    for fid in (0x300, 0x080, 0x200):
        bus.queue(_f(fid, 0.0))
    tx = bus.advance(1.0)
    assert [t.frame.can_id for t in tx] == [0x080, 0x200, 0x300]
    assert [t.start for t in tx] == pytest.approx([0.0, 100e-6, 200e-6])


def test_a_transmitting_frame_is_not_preempted():
    bus = bm.CanBus()
    bus.queue(_f(0x700, 0.0, 250e-6))
    bus.queue(_f(0x001, 10e-6))  # higher priority, queued during the first's transmission
    bus.queue(_f(0x002, 5e-6))
    tx = bus.advance(1.0)
    assert [t.frame.can_id for t in tx] == [0x700, 0x001, 0x002]
    assert tx[1].start == pytest.approx(250e-6)  # waits for the end (IFS included)


def test_a_frame_past_its_deadline_is_aborted():
    bus = bm.CanBus()
    bus.queue(_f(0x001, 0.0, 1e-3))
    late = _f(0x080, 0.0, deadline=0.5e-3)
    bus.queue(late)
    bus.queue(_f(0x100, 0.0))
    tx = bus.advance(1.0)
    assert [t.frame.can_id for t in tx] == [0x001, 0x100]
    assert bus.aborted == [late]


@pytest.mark.parametrize("load, seed", [(0.4, 0), (0.4, 3), (0.15, 1), (0.7, 2)])
def test_generated_background_has_the_requested_load(load, seed):
    msgs = bm.make_background(load, T, seed)
    assert bm.utilisation(msgs, T) == pytest.approx(load, abs=1e-9)
    bus = bm.CanBus()
    span = 20.0
    for f in bm.background_frames(msgs, T, seed):
        if f.t_queue > span:
            break
        bus.queue(f)
    tx = bus.advance(span)
    busy = sum(min(t.end, span) - t.start for t in tx)
    assert busy / span == pytest.approx(load, abs=0.01)  # measured on the bus
    assert len({m.can_id for m in msgs}) == len(msgs)


def test_response_time_hand_computed():
    # tau_bit 2 us; A (id 1, C 1 ms, T 5 ms), B (2, 1, 10), M (3, 1, 20), L (4, 2, 50):
    # B_M = 2 ms; w = 2 + ceil((w + tau)/5) + ceil((w + tau)/10) -> 2 + 1 + 1 = 4 (stable);
    # R_M = w + C = 5 ms.  Busy period 2 + 1 + 1 + 1 = 5 ms -> one instance.
    ms = 1e-3
    s = [Stream(1, ms, 5 * ms), Stream(2, ms, 10 * ms), Stream(3, ms, 20 * ms, name="M")]
    s.append(Stream(4, 2 * ms, 50 * ms))
    r = response_time(s[2], s, 2e-6)
    assert r.r_s == pytest.approx(5 * ms) and r.blocking_s == pytest.approx(2 * ms)
    assert r.instances == 1
    # the highest-priority frame: only blocking and itself
    assert response_time(s[0], s, 2e-6).r_s == pytest.approx(3 * ms)


def test_response_time_bound_never_exceeded_in_a_long_random_simulation():
    for seed in range(3):
        d = CanBusDelay(CanBusConfig(background_load=0.6), 0.02, 0.01, 0.05, seed=seed)
        rng = np.random.default_rng(seed)
        t, worst = 0.0, 0.0
        for _ in range(3000):  # sporadic samples, >= h apart, at random phases
            t += 0.02 + float(rng.exponential(0.01))
            worst = max(worst, d.delay_of(t))
        a = d.analysis
        assert worst <= a.worst_delay_s + 1e-12
        # the simulation does queue samples (blocking and interference), so the check bites
        assert worst > a.base_s + d.sample_bits.eof_s(d.timing) + 100e-6


def test_delays_offline_lie_in_bounds_and_in_order():
    d = CanBusDelay(CanBusConfig(), 0.02, 0.01, 0.05, seed=0)
    arr = [d.schedule_steps(k, 0.001) for k in range(0, 10000, 20)]
    steps = [a for a, _ in arr]
    assert steps == sorted(steps)
    for k, (a, tau) in zip(range(0, 10000, 20), arr, strict=True):
        assert 10 <= a - k <= 50 and 0.01 <= tau <= 0.05


def test_a_config_whose_worst_case_exceeds_tau_M_is_refused_before_the_run():
    with pytest.raises(InputError, match="exceeds tau_M 50 ms"):
        CanBusDelay(CanBusConfig(base_latency_s=0.0497), 0.02, 0.01, 0.05)
    # heavy background above the sample's priority: no bound at all
    hp = CanBusConfig(background_load=0.9, background_ids=(0x010, 0x07F))
    with pytest.raises(InputError, match="no response-time bound"):
        CanBusDelay(hp, 0.02, 0.01, 0.05)
    with pytest.raises(InputError, match="below tau_m"):
        CanBusDelay(CanBusConfig(base_latency_s=0.005), 0.02, 0.01, 0.05)


def _toml(tmp_path, net: str):
    p = tmp_path / "s.toml"
    p.write_text(f'duration_s = 1.0\n[network]\ndelay = "canbus"\n{net}\n')
    return p


def test_cli_refuses_the_config_in_one_line(tmp_path, run_cli):
    p = _toml(tmp_path, "base_latency_s = 0.0497")
    r = run_cli("simulate", "--scenario", str(p))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "exceeds tau_M" in lines[0]


@pytest.mark.parametrize(
    "net, field",
    [
        ("background_load = 1.5", "network.background_load"),
        ('bitrate = "fast"', "network.bitrate"),
        ("data_bitrate = -1", "network.data_bitrate"),
        ("background_ids = [5]", "network.background_ids"),
        ("base_latency_s = true", "network.base_latency_s"),
        ("bogus = 1", "unknown [network] keys ['bogus']"),
    ],
)
def test_bad_config_values_are_refused_naming_the_field(tmp_path, net, field):
    with pytest.raises(InputError) as e:
        scenario.load(str(_toml(tmp_path, net)))
    assert field in str(e.value) and "\n" not in str(e.value)


def test_other_delay_laws_refuse_bus_keys(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('[network]\ndelay = "uniform"\nbackground_load = 0.4\n')
    with pytest.raises(InputError, match="unknown \\[network\\] keys"):
        scenario.load(str(p))


# --- the shaper's use of the model, without processes or buses (emulator/canbus_shaper.py)


def _sample(seq: int):
    from can_hil.can import frames as fr

    return fr.encode_sensor_sample(seq, 0.1 * seq, 0.001, seq % 16)


def _shaper():
    from can_hil.emulator.canbus_shaper import CanBusShaper

    return CanBusShaper(0.02, 0.010, 0.050, seed=0, t0=100.0, cfg=CanBusConfig())


def _run(sh, frames, until):
    """Offer (rx, msg) in time order, advancing the model as the shaper's loop does."""
    for rx, msg in frames:
        sh.advance(rx)
        sh.observe(msg, rx)
        sh.offer(msg, rx)
    t = frames[0][0]
    while t < until:
        t += 0.001
        sh.advance(t)
    return sh.pop_due(1e9)


def test_shaper_delivers_each_sample_when_the_model_ends_its_transmission():
    sh = _shaper()
    out = _run(sh, [(100.0 + i * 0.02 + 0.0005, _sample(i)) for i in range(1, 100)], 102.5)
    assert [s for _, s, *_ in out] == list(range(1, 100))
    a = sh.analysis
    d = np.array([due - sent for _, _, sent, _, due in out])
    assert np.all(d >= a.best_delay_s - 1e-12) and np.all(d <= a.worst_delay_s + 1e-12)
    assert sh.modeled["background"] > 1000 and sh.dropped == {}


def test_shaper_aborts_samples_starved_by_a_flood_and_counts_them():
    from can_hil.emulator.inject import flood_frame

    sh = _shaper()
    frames = []
    t = 100.0
    while t < 101.0:  # the flood: 110 % of the modeled bus for 1 s
        frames.append((t, flood_frame()))
        t += 1.366e-3 / 1.1
    frames += [(100.0 + i * 0.02 + 0.0005, _sample(i)) for i in range(1, 75)]
    frames.sort(key=lambda f: f[0])
    out = _run(sh, frames, 102.0)
    seqs = [s for _, s, *_ in out]
    starved = [i for i in range(1, 75) if i not in seqs]
    assert sh.dropped["tx_timeout"] == len(starved) > 40
    assert all(due - sent <= sh.law.tau_M + 1e-12 for _, _, sent, _, due in out)
    assert seqs[-1] == 74  # after the flood's backlog, samples flow again
