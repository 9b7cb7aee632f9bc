"""The ECUs' decision logic without processes: the shaper's scheduling and the
actuator's sample gate, fed crafted frames."""

import can
import numpy as np

from can_hil.can import frames as fr
from can_hil.emulator.actuator_ecu import SampleGate, arrival_step
from can_hil.emulator.shaper import Shaper

H = 0.02


def sample(seq: int, counter: int, accel: float = 0.5) -> can.Message:
    return fr.encode_sensor_sample(seq, accel, 1e-3, counter % 16)


def test_shaper_delays_in_bounds_and_in_order():
    sh = Shaper(H, 0.010, 0.050, seed=1, t0=100.0)
    for i in range(200):
        sh.offer(sample(i, i), rx=100.0 + i * H + 0.001)
    out = sh.pop_due(1e9)
    seqs = [s for _, s, _, _, _ in out]
    delay = np.array([due - sent for _, _, sent, _, due in out])
    assert seqs == list(range(200))
    assert delay.min() >= 0.010 and delay.max() <= 0.050
    assert np.all(np.diff([due for *_, due in out]) >= 0)


def test_shaper_drops_a_corrupted_frame_without_holding_later_ones():
    sh = Shaper(H, 0.010, 0.050, seed=1, t0=100.0)
    sh.offer(sample(10, 10), rx=100.0 + 10 * H)
    bad = bytearray(sample(11, 11).data)
    bad[6] ^= 0x40  # a bit of Seq flips on the wire: CRC no longer matches
    sh.offer(
        can.Message(arbitration_id=fr.ID_SENSOR_SAMPLE, data=bytes(bad), is_extended_id=False),
        rx=100.0 + 11 * H,
    )
    sh.offer(sample(12, 12), rx=100.0 + 12 * H)
    out = sh.pop_due(1e9)
    assert [s for _, s, *_ in out] == [10, 12]
    assert sh.dropped == {"e2e_crc": 1}
    assert max(due - sent for _, _, sent, _, due in out) <= 0.050


def test_shaper_drops_seq_implausible_for_the_clock():
    sh = Shaper(H, 0.010, 0.050, seed=1, t0=100.0)
    sh.offer(sample(3000, 0), rx=100.0 + 5 * H)  # valid CRC, but 60 s in the future
    sh.offer(sample(6, 1), rx=100.0 + 6 * H)
    assert [s for _, s, *_ in sh.pop_due(1e9)] == [6]
    assert sh.dropped == {"implausible_seq": 1}


def decoded(msg):
    return fr.decode(msg)


def test_gate_forged_counter_jump_costs_no_genuine_frame():
    g = SampleGate(sps=20)
    k = 1000
    assert isinstance(g.check(decoded(sample(40, 0)), k), tuple)
    assert g.check(decoded(sample(41, 5)), k) == "e2e_counter_wrong_sequence"  # forged
    r = g.check(decoded(sample(42, 1)), k)  # the genuine next frame
    assert isinstance(r, tuple) and r[0] == 42 and np.allclose(r[1], [0.5, 1e-3])


def test_gate_tolerates_a_lost_frame_and_follows_a_restarted_sender():
    g = SampleGate(sps=20)
    k = 5000
    assert isinstance(g.check(decoded(sample(10, 3)), k), tuple)
    assert isinstance(g.check(decoded(sample(12, 5)), k), tuple)  # counter 4 lost: OK
    # the sensor restarts: its counter starts again at 0 -> resync after 3 frames
    got = [g.check(decoded(sample(100 + i, i)), k) for i in range(5)]
    assert got[:3] == ["e2e_counter_wrong_sequence"] * 3
    assert all(isinstance(r, tuple) for r in got[3:])


def test_gate_rejects_repeats_future_and_bad_frames():
    g = SampleGate(sps=20)
    k = 1000  # sample 50 is the current one
    assert isinstance(g.check(decoded(sample(40, 0)), k), tuple)
    assert g.check(decoded(sample(40, 1)), k) == "seq_repeated"
    assert g.check(decoded(sample(51, 1)), k) == "seq_from_future"
    m = sample(41, 1)
    short = can.Message(
        arbitration_id=fr.ID_SENSOR_SAMPLE_DELIVERED, data=m.data[:5], is_extended_id=False
    )
    assert g.check(decoded(short), k) == "wrong_dlc"
    assert g.accepted == 1


def test_clock_conversion_survives_a_stall_between_the_reads(monkeypatch):
    """A process held between its wall and monotonic reads must not shift the run's t0."""
    import time as _time

    import can

    from can_hil.emulator import node

    true_offset = 1_000_000.0
    mono = iter([10.000, 10.100])  # the first bracket: held 30 ms before the 2nd wall read
    wall = iter(
        [true_offset + 9.999, true_offset + 10.030, true_offset + 10.10001, true_offset + 10.10002]
    )
    monkeypatch.setattr(_time, "monotonic", lambda: next(mono))
    monkeypatch.setattr(_time, "time", lambda: next(wall))
    off, now_wall = node.wall_minus_monotonic()
    assert abs(off - true_offset) < 2e-5 and now_wall == true_offset + 10.10002
    mono = iter([20.0])
    wall = iter([true_offset + 20.0, true_offset + 20.00001])
    msg = can.Message(timestamp=true_offset + 19.99)  # kernel receive time, 10 ms ago
    assert abs(node.rx_monotonic(msg) - 19.99) < 2e-5


def test_a_late_loop_applies_a_sample_at_the_step_it_arrived_in():
    """The actuator loop processing step k while real time is at step k_now (it overran):
    a frame that arrived during step j's period is applied at step j + 1, never before
    the step being processed nor after real time; on time, that is the step itself."""
    t0, dt, off = 100.0, 0.001, 1.7e9  # monotonic start, step, wall - monotonic (s)
    wall = lambda t: t + off  # noqa: E731
    # on time: arrived during the previous step's period -> this step
    assert arrival_step(wall(t0 + 41.5e-3), off, t0, dt, 42, 42) == 42
    # 30 ms late: step 42 processed at real step 72; a frame of step 60's period -> 61
    assert arrival_step(wall(t0 + 60.2e-3), off, t0, dt, 42, 72) == 61
    # stamps outside [k, k_now] are clipped; no stamp -> the step being processed
    assert arrival_step(wall(t0 + 10e-3), off, t0, dt, 42, 72) == 42
    assert arrival_step(wall(t0 + 90e-3), off, t0, dt, 42, 72) == 72
    assert arrival_step(0.0, off, t0, dt, 42, 72) == 42
    # and the gate judges "from the future" against that step: sample 3 (step 60 at
    # 20 steps per sample) is genuine at step 61, from the future at step 42
    g = SampleGate(20)
    m = fr.encode_sensor_sample(3, 0.1, 0.001, 0)
    d = fr.decode(fr.as_delivered(m))
    assert g.check(d, 42) == "seq_from_future"
    assert g.check(d, 61)[0] == 3


def test_shaper_serves_every_corner_in_order_with_the_offline_seeds():
    """Four corners' samples interleaved: each delivered on its own delivered ID, bytes
    verbatim, in order per corner, in due order overall, each corner's delays the draws
    of the offline full-car simulator's seed for that corner (less the guard)."""
    from can_hil.control.delay import BoundedDelay
    from can_hil.model.vehicle import corner_seeds

    sh = Shaper(H, 0.010, 0.050, seed=3, t0=100.0, guard=0.001)
    sent: dict[str, list[tuple[int, bytes]]] = {c: [] for c in fr.CORNERS}
    for i in range(120):
        for j, c in enumerate(fr.CORNERS):
            if (i + j) % (j + 1) == 0:  # each corner its own release pattern
                m = fr.encode_sensor_sample(i, 0.1 * j, 1e-3, len(sent[c]) % 16, corner=c)
                sent[c].append((i, bytes(m.data)))
                sh.offer(m, rx=100.0 + i * H + 0.001)
    out = sh.pop_due(1e9)
    assert np.all(np.diff([due for *_, due in out]) >= 0)
    for j, c in enumerate(fr.CORNERS):
        mine = [
            (m, q, s_, tau)
            for m, q, s_, tau, _ in out
            if fr.corner_of_id(m.arbitration_id, fr.SENSOR_SAMPLE_DELIVERED) == (True, c)
        ]
        assert [(q, bytes(m.data)) for m, q, _, _ in mine] == sent[c]
        ref = BoundedDelay(0.011, 0.049, seed=corner_seeds(3)[j])
        assert [tau for *_, tau in mine] == [ref.draw() for _ in mine]
    assert sh.dropped == {}


def test_rig_io_corner_groups_are_separate(monkeypatch):
    """Each corner's plant and command channels in its own group of the block."""
    import secrets
    from multiprocessing import resource_tracker

    from can_hil.emulator.rigio import RigIO

    # owner and readers in one process here: the readers must not drop the owner's record
    monkeypatch.setattr(resource_tracker, "unregister", lambda *a: None)
    name = f"canhil-test-{secrets.token_hex(3)}"
    owner = RigIO(name, create=True)
    try:
        ios = {c: RigIO(name, corner=c) for c in (None, *fr.CORNERS)}
        for j, io in enumerate(ios.values()):
            io.write_plant(j, 0.1 * j, float(j), 0.01 * j, 10.0 * j, 9.0 * j, 0.5)
            io.write_command(j, -100.0 * j, j % 2)
        for j, (c, io) in enumerate(ios.items()):
            reader = RigIO(name, corner=c)
            p = reader.read_plant()
            reader.close()
            assert (p.k, p.accel, p.u_applied) == (j, float(j), 10.0 * j), c
            assert io.read_command() == (j, -100.0 * j, j % 2)
        for io in ios.values():
            io.close()
    finally:
        owner.close(unlink=True)
