"""Batched offline closed loop: B independent loops advanced together as arrays.

Each loop of a batch has its own scenario (road, fault profile, speed, delay
law and bounds, seed); all share one controller, one plant, one step dt and
one duration, so the per-step Python work (a handful of numpy calls on
(B, .) arrays) is paid once per batch instead of once per run.

The rules are the single-run simulator's (sim.simulate), called over a batch
axis: the trigger decides with control.trigger.releases, packets are
scheduled with control.delay.draw_delays / grid_bounds / arrival_steps, the
ZOH and the eq. 12 history use control.history.delayed_sample_index /
ring_slot / read_state (a piece starts where starts_piece holds), the DOFC is
the same control.dofc.DiscreteDofc and the plant the same discretize_plant.
Per step k, in the single-run order: record xt at a sampling instant and
offer y to the trigger, deliver the packets due at k, refresh the delayed
state at the start of a piece, advance plant and controller.  What the
network does in a sampling period (which packets arrive when, which pieces
start, the states they read) is decided at its sampling instant for all
loops at once (_Loop._period); the steps only switch the values in.

When every loop of the batch has the same rho(t) (one fault profile), a
step is one matrix for all loops, built per chunk as sim.simulate builds it
(blended K(rho), Df(rho), the force rho Gu Df(rho)): one product per step
advances plant and controller and gives uf (_Loop.run_chunk_shared).
Otherwise K(rho) v = K_1 v + a1 (K_0 - K_1) v per loop (_Loop.run_chunk).

Only the metrics are kept (accumulated over chunks of steps), so memory is
O(B * chunk), independent of the duration and of the number of batches.
Each loop's metrics equal sim.simulate's for its scenario to ~1e-11
relative (floating-point summation order differs; tests/test_batch.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from can_hil.control.controller import Controller, check_network, check_trigger
from can_hil.control.delay import arrival_steps, draw_delays, grid_bounds
from can_hil.control.dofc import discretize
from can_hil.control.history import (
    delayed_sample_index,
    read_state,
    ring_length,
    ring_slot,
)
from can_hil.control.network import network_bounds
from can_hil.control.trigger import releases
from can_hil.errors import InputError
from can_hil.model.plant import G, discretize_plant
from can_hil.model.scenario import Scenario
from can_hil.sim.metrics import summary_values
from can_hil.sim.wk import MTVV_TAU_S, iso2631_values, wk_discrete

# steps whose exogenous inputs and states are held at once: about CHUNK_CELLS / B (in
# [25, 100]), so a chunk's states (4 x 8 bytes a loop and step, 1.6 MB) stay in cache for
# the metrics pass (1,000 bump runs of the paper controller, one loaded core: 0.58 ms/run
# at 50 or 100 steps, 0.63 at 200; 2,000 runs 0.50-0.52 at 50, 0.52-0.58 at 100)
CHUNK_CELLS = 50_000
EXO_STEPS = 500  # steps of rho(t) and road rates per profile or road computed at once
NEVER = np.iinfo(np.int64).max


@dataclass
class BatchResult:
    """Per-loop metrics, each an array of shape (B,) (SI units, as sim.metrics.summary)."""

    controller_name: str
    rms_accel: np.ndarray  # m/s^2
    peak_accel: np.ndarray  # m/s^2
    sampled: np.ndarray  # samples offered to the trigger
    transmitted: np.ndarray  # packets released
    max_deflection: np.ndarray  # m
    max_tyre_load: np.ndarray  # 1
    max_force: np.ndarray  # N, max |uf|
    rms_force: np.ndarray  # N
    missing_history: np.ndarray
    aw_rms: np.ndarray  # m/s^2, ISO 2631-1 Wk-weighted r.m.s. (sim/wk.py), filter from rest
    aw_peak: np.ndarray  # m/s^2, max |a_w| (the crest factor's numerator)
    mtvv: np.ndarray  # m/s^2, ISO 2631-1 MTVV (sim.wk.mtvv, tau = 1 s)
    vdv: np.ndarray  # m/s^1.75, ISO 2631-1 VDV (sim.wk.vdv)
    duration_s: float = 0.0  # s, the record's length T (n_steps dt)

    def summaries(self) -> list[dict]:
        """One dict per loop with the keys of sim.metrics.summary (`simulate --json`)."""
        return [
            summary_values(
                float(self.rms_accel[b]),
                float(self.peak_accel[b]),
                float(self.max_deflection[b]),
                float(self.max_tyre_load[b]),
                float(self.max_force[b]),
                float(self.rms_force[b]),
                int(self.sampled[b]),
                int(self.transmitted[b]),
            )
            | {"aw_rms_mps2": float(self.aw_rms[b])}
            | iso2631_values(
                float(self.aw_rms[b]),
                float(self.aw_peak[b]),
                float(self.mtvv[b]),
                float(self.vdv[b]),
                self.duration_s,
            )
            for b in range(self.rms_accel.size)
        ]


def _unique(items: list) -> tuple[list, np.ndarray]:
    """Distinct items (hashable) in first-seen order and each item's index among them."""
    seen: dict = {}
    inv = np.array([seen.setdefault(it, len(seen)) for it in items], dtype=np.int64)
    return list(seen), inv


def simulate_batch(
    scenarios: list[Scenario], ctrl: Controller | None, chunk: int | None = None
) -> BatchResult:
    """Run every scenario with controller `ctrl` (None = passive) as one batch.

    All scenarios must share step_s, duration_s and plant."""
    if not scenarios:
        raise InputError("an empty batch")
    sc0 = scenarios[0]
    for sc in scenarios:
        if (sc.step_s, sc.duration_s, sc.plant) != (sc0.step_s, sc0.duration_s, sc0.plant):
            raise InputError("a batch's scenarios must share step_s, duration_s and plant")
    B = len(scenarios)
    dt = sc0.step_s
    plant = discretize_plant(sc0.plant, dt)
    n_steps = round(sc0.duration_s / dt)
    if n_steps < 1:
        raise InputError(f"duration {sc0.duration_s} s is shorter than one step {dt} s")
    faults, f_inv = _unique([sc.fault_spec for sc in scenarios])
    roads, r_inv = _unique([sc.road for sc in scenarios])
    profiles = [scenarios[int(np.argmax(f_inv == j))].fault() for j in range(len(faults))]

    if chunk is None:
        chunk = min(100, max(25, CHUNK_CELLS // B))
    chunk = max(1, min(chunk, n_steps))
    acc = _Accumulators(B, dt, chunk)
    shared = ctrl is not None and len(profiles) == 1  # one rho(t): one matrix per step
    loop = None if ctrl is None else _Loop(scenarios, ctrl, plant, n_steps, shared)
    if loop is not None and shared:
        Ms = np.empty((chunk, *loop.M.shape))
        Ms[:] = loop.M
        # x[c0 + kk] in OUT[kk, :4]; uf and the body acceleration of step c0 + kk in
        # OUT[kk + 1, -2] and OUT[kk + 1, -1]
        OUT = np.zeros((chunk + 1, loop.M.shape[0], B))
    # every per-chunk array is allocated once: a worker's allocator (Dask sets
    # MALLOC_TRIM_THRESHOLD_) would otherwise map and fault in fresh pages each chunk
    X = np.empty((chunk, 4, B))
    UF = np.zeros((chunk, B))
    rho, a1, w = np.empty((chunk, B)), np.empty((chunk, B)), np.empty((chunk + 1, B))
    x = np.zeros((4, B))
    # each distinct fault profile and road is evaluated over blocks of about EXO_STEPS
    # steps (one Python call per profile or road and block, not per chunk)
    block = chunk * max(1, EXO_STEPS // chunk)
    for c0 in range(0, n_steps, chunk):
        n = min(chunk, n_steps - c0)
        o = c0 % block  # the chunk's offset in its block
        if o == 0:
            t = np.arange(c0, min(c0 + block, n_steps) + 1) * dt
            rho_b = np.stack([np.asarray(p(t[:-1]), dtype=float) for p in profiles], axis=1)
            w_b = np.stack([np.asarray(r.w(t), dtype=float) for r in roads], axis=1)
        rho_u, w_u = rho_b[o : o + n], w_b[o : o + n + 1]
        np.take(rho_u, f_inv, axis=1, out=rho[:n], mode="clip")  # "raise" buffers
        np.take(w_u, r_inv, axis=1, out=w[: n + 1], mode="clip")  # road rates, m/s
        if loop is not None and shared:
            rho_1 = np.ascontiguousarray(rho_u[:, 0])
            loop.run_chunk_shared(c0, rho_1, loop.ctrl.weights(rho_1), w[: n + 1], Ms, OUT)
            acc.add(OUT[:n, :4], OUT[1 : n + 1, -2], plant, sc0, OUT[1 : n + 1, -1])
            OUT[0, :4] = OUT[n, :4]
            continue
        if loop is None:
            road = w[:n, None, :] * plant.Gw0[:, None] + w[1 : n + 1, None, :] * plant.Gw1[:, None]
            for kk in range(n):
                X[kk] = x
                x = plant.Phi @ x + road[kk]
        else:
            # vertex weights per fault profile (n, profiles, vertices); each loop's are its
            # profile's (elementwise in rho: the same numbers), a1 those of vertex 0
            W_u = np.ascontiguousarray(loop.ctrl.weights(rho_u).transpose(0, 2, 1))
            np.take(W_u[:, 0], f_inv, axis=1, out=a1[:n], mode="clip")
            loop.run_chunk(c0, rho[:n], a1[:n], W_u, f_inv, w[: n + 1], X[:n], UF[:n])
        acc.add(X[:n], UF[:n], plant, sc0)
    sampled = np.zeros(B, dtype=np.int64) if loop is None else loop.sampled
    transmitted = np.zeros(B, dtype=np.int64) if loop is None else loop.npk
    missing = np.zeros(B, dtype=np.int64) if loop is None else loop.missing
    return acc.result(
        "passive" if ctrl is None else ctrl.name, n_steps, sampled, transmitted, missing
    )


def _sos_run(sos: np.ndarray, x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Second-order sections in transposed direct form II (the recursion of
    scipy.signal.sosfilt) over the columns of x (n, m); z (sections, 2, m) in place."""
    y = np.empty_like(x)
    for k in range(x.shape[0]):
        cur = x[k]
        for j, (b0, b1, b2, _, a1, a2) in enumerate(sos):
            new = b0 * cur + z[j, 0]
            z[j, 0] = b1 * cur - a1 * new + z[j, 1]
            z[j, 1] = b2 * cur - a2 * new
            cur = new
        y[k] = cur
    return y


@lru_cache(maxsize=8)
def _wk_chunk(dt: float, n: int) -> np.ndarray:
    """The Wk filter (sim.wk.wk_discrete(dt)) over n steps as one linear map:
    [a_w[0..n-1]; z_end] = F @ [a[0..n-1]; z_0], z the sections' states (2 per section).

    Its columns are the filter's responses to a unit impulse at each step and to a
    unit initial state, so a chunk is one matrix product over the whole batch."""
    sos = wk_discrete(dt)
    nz = 2 * sos.shape[0]
    x = np.zeros((n, n + nz))
    x[:, :n] = np.eye(n)
    z = np.zeros((nz, n + nz))
    z[:, n:] = np.eye(nz)
    z = z.reshape(sos.shape[0], 2, n + nz)
    y = _sos_run(sos, x, z)
    F = np.vstack([y, z.reshape(nz, n + nz)])
    F.setflags(write=False)
    return F


def _absmax(a: np.ndarray) -> np.ndarray:
    """max |a| over axis 0, without the temporary |a|: max(max a, -min a) (exact)."""
    return np.maximum(a.max(axis=0), -a.min(axis=0))


class _Accumulators:
    """Running sums and maxima of the metrics over chunks of steps."""

    def __init__(self, B: int, dt: float, chunk: int) -> None:
        # the Wk filter runs through the chunks with its state carried, from rest, so
        # a_w equals the single run's sim.wk.aw_rms over the whole record (to rounding):
        # ain = [accel of the chunk; filter state], aout = [a_w of the chunk; next state]
        self.dt = dt
        self.nz = nz = 2 * wk_discrete(dt).shape[0]
        self.ain = np.zeros((chunk + nz, B))
        self.aout = np.empty((chunk + nz, B))
        self.tmp = np.empty((chunk, B))
        self.ss_aw = np.zeros(B)
        self.s4_aw = np.zeros(B)  # sum of a_w^4 (VDV)
        self.pk_aw = np.zeros(B)
        # MTVV: the running sum S_k of a_w^2; slot k mod W of the ring holds S_{k-W}
        # (zero before the record), so the window sum of step k is S_k - ring[k mod W]
        self.W = max(1, round(MTVV_TAU_S / dt))
        self.ring = np.zeros((self.W, B))
        self.S = np.zeros(B)
        self.k = 0
        self.mx_win = np.zeros(B)
        self.ss_acc = np.zeros(B)
        self.ss_uf = np.zeros(B)
        self.pk_acc = np.zeros(B)
        self.pk_defl = np.zeros(B)
        self.pk_tyre = np.zeros(B)
        self.pk_uf = np.zeros(B)

    def add(
        self, X: np.ndarray, UF: np.ndarray, plant, sc: Scenario, acc: np.ndarray | None = None
    ) -> None:
        """X: states x[k] (n, 4, B); UF: delivered forces (n, B); acc: the body
        accelerations C1[0] x + D1[0] uf (n, B) if already known."""
        n, nz = UF.shape[0], self.nz
        c = plant.C1[0]
        ain = self.ain[: n + nz]
        if n < self.ain.shape[0] - nz:  # a shorter last chunk: the state follows the accel
            ain[n:] = self.ain[-nz:]
        accel, tmp = ain[:n], self.tmp[:n]
        if acc is not None:
            np.copyto(accel, acc)
        else:
            np.multiply(UF, plant.D1[0], out=accel)
            for j in range(4):  # C1[0] @ x[k] as four axpys: no transposed copy of X
                np.multiply(X[:, j], c[j], out=tmp)
                accel += tmp
        self.ss_acc += np.einsum("kb,kb->b", accel, accel)
        aout = self.aout[: n + nz]
        np.matmul(_wk_chunk(self.dt, n), ain, out=aout)
        self.ain[-nz:] = aout[n:]  # the filter state for the next chunk
        aw = aout[:n]
        self.ss_aw += np.einsum("kb,kb->b", aw, aw)
        a2 = np.square(aw, out=tmp)
        self.s4_aw += np.einsum("kb,kb->b", a2, a2)
        np.maximum(self.pk_aw, _absmax(aw), out=self.pk_aw)
        S = np.cumsum(a2, axis=0)
        S += self.S
        self.S = S[-1].copy()
        for lo in range(0, n, self.W):  # chunks longer than the window: in pieces of W
            hi = min(n, lo + self.W)
            slots = (self.k + np.arange(lo, hi)) % self.W
            win = S[lo:hi] - self.ring[slots]
            np.maximum(self.mx_win, win.max(axis=0), out=self.mx_win)
            self.ring[slots] = S[lo:hi]
        self.k += n
        self.ss_uf += np.einsum("kb,kb->b", UF, UF)
        np.maximum(self.pk_acc, _absmax(accel), out=self.pk_acc)
        np.maximum(self.pk_uf, _absmax(UF), out=self.pk_uf)
        np.maximum(self.pk_defl, _absmax(X[:, 0]), out=self.pk_defl)
        p = sc.plant
        # max |kt x1 / ((ms + mu) g)| = kt / ((ms + mu) g) max |x1| (a positive scale)
        tyre = (p.kt / ((p.ms + p.mu) * G)) * _absmax(X[:, 1])
        np.maximum(self.pk_tyre, tyre, out=self.pk_tyre)

    def result(self, name, n_steps, sampled, transmitted, missing) -> BatchResult:
        return BatchResult(
            controller_name=name,
            rms_accel=np.sqrt(self.ss_acc / n_steps),
            peak_accel=self.pk_acc,
            sampled=sampled,
            transmitted=transmitted,
            max_deflection=self.pk_defl,
            max_tyre_load=self.pk_tyre,
            max_force=self.pk_uf,
            rms_force=np.sqrt(self.ss_uf / n_steps),
            missing_history=missing,
            aw_rms=np.sqrt(self.ss_aw / n_steps),
            aw_peak=self.pk_aw,
            mtvv=np.sqrt(np.maximum(self.mx_win, 0.0) * self.dt / MTVV_TAU_S),
            vdv=(self.s4_aw * self.dt) ** 0.25,
            duration_s=n_steps * self.dt,
        )


class _Loop:
    """The state of B controlled loops: plant, DOFC, trigger registers, packets, history rings.

    Arrays carry the batch on their last axis (contiguous rows of B numbers),
    so each per-step operation is one numpy call on (., B) blocks."""

    def __init__(
        self, scs: list[Scenario], ctrl: Controller, plant, n_steps: int, shared: bool = False
    ) -> None:
        B = len(scs)
        dt = scs[0].step_s
        self.dt, self.plant, self.B = dt, plant, B
        dd = discretize(ctrl, dt)
        self.sps = sps = dd.steps_per_sample
        self.h = h = ctrl.network.h
        self.ctrl = ctrl
        nc, nv = ctrl.nc, len(ctrl.vertices)
        ny = dd.K.shape[2] - 2 * nc
        self.nc, self.nv, self.ny = nc, nv, ny
        check_trigger(ctrl.trigger.eps, ctrl.trigger.Omega, ny)
        self.eps2 = float(ctrl.trigger.eps) ** 2
        self.Omega = np.asarray(ctrl.trigger.Omega, dtype=float)
        # state s = [x (4), v = [xt (nc), xd (nc), yt (ny)], a1 v] x B, a1 the weight of
        # vertex 0: K(rho) v = K_1 v + a1 (K_0 - K_1) v (the weights sum to 1), so one
        # product M @ s gives Phi x, the next xt and u = Df(rho) xt
        # (the last two rows hold the road rates w[k], w[k+1]: Gw0 w[k] + Gw1 w[k+1])
        #
        # shared: every loop has the same rho(t) (one fault profile), so the step's
        # matrices are the same for all: as sim.simulate, the step's transition of
        # s = [x, xt, xd, yt, w] x B is one matrix Ms[k] (blended K(rho), Df(rho) and the
        # force rho Gu Df(rho) xt, built per chunk), and its product gives the next x
        # and xt, uf[k] and the body acceleration y[0] at once (run_chunk_shared)
        m = 2 * nc + ny
        self.ixt, self.ixd, self.iyt, self.iw = 4, 4 + nc, 4 + 2 * nc, 4 + m
        ns = 4 + m * (2 if nv == 2 and not shared else 1) + 2
        self.ir = ns - 2
        if nv > 2:
            raise InputError("the batched simulator takes controllers of 1 or 2 vertices")
        M = np.zeros((4 + nc + (2 if shared else 1), ns))
        M[:4, :4] = plant.Phi
        M[:4, self.ir] = plant.Gw0
        M[:4, self.ir + 1] = plant.Gw1
        if shared:
            self.dd = dd
            M[-1, :4] = plant.C1[0]  # accel = C1[0] x + D1[0] uf
        else:
            M[4 : 4 + nc, 4 : 4 + m] = dd.K[-1]
            M[4 + nc, 4 : 4 + nc] = dd.Df[-1]
            if nv == 2:
                M[4 : 4 + nc, 4 + m : 4 + 2 * m] = dd.K[0] - dd.K[1]
                M[4 + nc, 4 + m : 4 + m + nc] = dd.Df[0] - dd.Df[1]
        self.M, self.Df = M, dd.Df
        self.s = np.zeros((ns, B))
        self.P = np.empty((M.shape[0], B))
        # network: per-loop bounds, grid points and predrawn delays (same stream as BoundedDelay)
        limit = scs[0].duration_s - 1e-12
        n_samples = sum(1 for k in range(0, n_steps, sps) if (k // sps) * h < limit)
        self.limit = limit
        lo, hi, tauM, draws = [], [], [], []
        for sc in scs:
            _, tau_m, tau_M = network_bounds(sc, ctrl)
            check_network(1.0, tau_m, tau_M)
            if sc.delay == "canbus":
                raise InputError(
                    "network.delay canbus: not in the batched simulator; use can-hil simulate"
                )
            a, b = grid_bounds(tau_m, tau_M, dt)
            lo.append(a)
            hi.append(b)
            tauM.append(tau_M)
            rng = np.random.default_rng(sc.seed)
            draws.append(draw_delays(rng, sc.delay, tau_m, tau_M, size=max(n_samples, 1)))
        self.lo, self.hi = np.array(lo), np.array(hi)
        self.draws = np.array(draws).ravel()  # loop b's j-th packet: draws[b * n + j]
        self.n_draws = max(n_samples, 1)
        self.last_arr = np.full(B, -np.inf)
        self.n_steps = n_steps
        # packets in flight, in sending order: loop, arrival step, sample index, y (n, ny).
        # A packet that arrives in the same step as the loop's next one is dropped when
        # that one is sent: of the packets delivered in one step the ZOH holds the last
        # (as sim.simulate), so it never shows.
        self.p_loop = np.zeros(0, dtype=np.int64)
        self.p_arr = np.zeros(0, dtype=np.int64)
        self.p_seq = np.zeros(0, dtype=np.int64)
        self.p_y = np.zeros((0, ny))
        # trigger registers
        self.last = np.zeros((B, ny))
        self.has_last = np.zeros(B, dtype=bool)
        # ZOH + eq. 12 history: each loop's last delivered packet (i_k, arrival step k_arr)
        # and the ring of controller states at the sampling instants, ring[slot, loop]
        self.L = L = ring_length(h, max(tauM))
        # flat, slot-major (row slot * B + loop): np.take on one index is ~6x faster than
        # fancy indexing on two
        self.ring = np.zeros((L * B, nc))
        self.tags = np.full(L * B, -1, dtype=np.int64)
        # (a piece's step in the period, sortable by the radix sort of small integers)
        self.kp_type = np.int16 if sps < 2**15 else np.int64
        self.i_k = np.full(B, -1, dtype=np.int64)
        self.k_arr = np.zeros(B, dtype=np.int64)
        self.rows = np.arange(B)
        self.kk = np.arange(sps)[:, None]
        # the current sampling period, decided at its start (_period): the arrivals by
        # step {k: (loops, [xd; yt] (nc + ny, loops))}, and by r = k - k0 the loops that
        # start a piece after an earlier packet, with its delayed state [(loops, xd)]
        self.arrivals: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.pieces: list[tuple[np.ndarray, np.ndarray]] = []
        self.first = np.zeros(B, dtype=np.int64)
        self.steps = np.arange(sps + 1)
        self.sampled = np.zeros(B, dtype=np.int64)
        self.npk = np.zeros(B, dtype=np.int64)
        self.missing = np.zeros(B, dtype=np.int64)

    def _sample(self, k: int, rho_k: np.ndarray | float, W_k: np.ndarray) -> None:
        """Sampling instant k: record xt, offer y to the trigger, send the released packets."""
        s, i = self.s, k // self.sps
        xt = s[self.ixt : self.ixd]
        slot = ring_slot(i, self.L)
        self.ring[slot * self.B : (slot + 1) * self.B] = xt.T
        self.tags[slot * self.B : (slot + 1) * self.B] = i
        if not i * self.h < self.limit:
            return
        u = ((self.Df @ xt) * W_k).sum(axis=0)
        y = (self.plant.C1 @ s[:4] + np.outer(self.plant.D1, rho_k * u)).T  # (B, ny)
        self.sampled += 1
        idx = np.flatnonzero(releases(y, self.last, self.has_last, self.eps2, self.Omega))
        if idx.size == 0:
            return
        self.last[idx] = y[idx]
        self.has_last[idx] = True
        tau = np.take(self.draws, idx * self.n_draws + self.npk[idx])
        self.npk[idx] += 1
        prev = self.last_arr[idx]
        arr = arrival_steps(k, tau, self.dt, self.lo[idx], self.hi[idx], prev)
        self.last_arr[idx] = arr
        arr = arr.astype(np.int64)
        same = arr == prev  # the loop's previous packet arrives in the same step: drop it
        if same.any():
            drop = np.zeros(self.B, dtype=bool)
            drop[idx[same]] = True
            keep = np.logical_not(drop[self.p_loop] & (self.p_arr == self.last_arr[self.p_loop]))
            self._keep(keep)
        self.p_loop = np.concatenate((self.p_loop, idx))
        self.p_arr = np.concatenate((self.p_arr, arr))
        self.p_seq = np.concatenate((self.p_seq, np.full(idx.size, i, dtype=np.int64)))
        self.p_y = np.concatenate((self.p_y, y[idx]))

    def _keep(self, keep: np.ndarray) -> None:
        self.p_loop, self.p_arr = self.p_loop[keep], self.p_arr[keep]
        self.p_seq, self.p_y = self.p_seq[keep], self.p_y[keep]

    def _period(self, k0: int) -> None:
        """At sampling instant k0 (after _sample): decide the period k0 .. k0 + sps - 1.

        Per step k, as sim.simulate: deliver the packets due at k (the last one is held;
        its arrival starts piece j = 1 of eq. 12, whose delayed state is read at once),
        else, if k starts a piece after the last arrival, read its delayed state.  Each
        packet arriving in the period was sent at or before k0 and each state a piece
        reads was recorded at or before k0, so all of it is gathered now, vectorized
        over the loops; run_chunk switches the values in at their steps."""
        sps, L = self.sps, self.L
        # the piece the last packet delivered before k0 starts in this period: at k0 + kp,
        # where starts_piece(k0 + kp, k_arr, sps) holds (k0 is a multiple of sps)
        kp = self.k_arr % sps
        d = delayed_sample_index(self.i_k, self.k_arr, k0 + kp, sps)
        slot = ring_slot(d, L)
        f = slot * self.B + self.rows  # flat (slot, loop) index of ring and tags
        usable, missing = read_state(d, np.take(self.tags, f), 0)
        fires = self.i_k >= 0
        # the packets that arrive in the period (and before the run ends)
        due = self.p_arr < min(k0 + sps, self.n_steps)
        self.arrivals.clear()
        if due.any():
            loop, arr, seq, y = self.p_loop[due], self.p_arr[due], self.p_seq[due], self.p_y[due]
            self._keep(np.logical_not(due))
            d_a = delayed_sample_index(seq, arr, arr, sps)  # = seq: the arrival's own piece
            slot_a = ring_slot(d_a, L)
            f_a = slot_a * self.B + loop
            usable_a, missing_a = read_state(d_a, np.take(self.tags, f_a), 0)
            np.add.at(self.missing, loop, missing_a)  # one read per loop and step
            # by step (sending order within a step: one packet per loop and step)
            order = np.argsort(arr, kind="stable")
            arr_o, loop_o = arr[order], loop[order]
            z = np.empty((self.nc + self.ny, loop.size))  # [xd; yt] of each arrival
            xd_a = np.take(self.ring, f_a[order], axis=0)
            if not usable_a.all():
                xd_a[np.logical_not(usable_a[order])] = 0.0
            z[: self.nc] = xd_a.T
            z[self.nc :] = y[order].T
            bounds = (np.flatnonzero(arr_o[1:] != arr_o[:-1]) + 1).tolist()
            for a, b in zip([0, *bounds], [*bounds, arr.size], strict=True):
                self.arrivals[int(arr_o[a])] = (loop_o[a:b], z[:, a:b])
            # the registers after the period: each loop's last arrival, the latest in
            # both sample index and step (in order, one per step)
            np.maximum.at(self.i_k, loop, seq)
            np.maximum.at(self.k_arr, loop, arr)
            # the old piece starts only if no packet arrived before (or at) its step
            first = self.first
            first.fill(sps)
            np.minimum.at(first, loop, arr - k0)
            fires &= kp < first
        # by step: the loops whose piece starts there and its state (the ring holds them)
        on = np.flatnonzero(fires)
        on = on[np.argsort(kp[on].astype(self.kp_type), kind="stable")]
        xd = np.take(self.ring, f[on], axis=0)  # (loops, nc)
        if not usable.all():
            xd[np.logical_not(usable[on])] = 0.0
            self.missing[on] += missing[on] & (k0 + kp[on] < self.n_steps)
        xd = np.ascontiguousarray(xd.T)
        cut = np.searchsorted(kp[on], self.steps).tolist()
        self.pieces = [(on[a:b], xd[:, a:b]) for a, b in zip(cut[:-1], cut[1:], strict=True)]

    def run_chunk(
        self,
        c0: int,
        rho: np.ndarray,
        a1: np.ndarray,
        W_u: np.ndarray,
        f_inv: np.ndarray,
        w: np.ndarray,
        X: np.ndarray,
        UF: np.ndarray,
    ) -> None:
        """Advance steps c0 .. c0 + n - 1 for rho (n, B), vertex weights W_u[k, :, f_inv]
        (a1 = those of vertex 0, (n, B)) and road rates w (n + 1, B) m/s; into X the
        states x[k] (n, 4, B), into UF the delivered forces uf[k] = rho u (n, B)."""
        n, nc, nv, sps = rho.shape[0], self.nc, self.nv, self.sps
        s, M, P = self.s, self.M, self.P
        Gu = self.plant.Gu[:, None]
        x, xt = s[:4], s[self.ixt : self.ixd]
        v, av, wk = s[4 : self.iw], s[self.iw : self.ir], s[self.ir :]
        ixd, iyt, iw, arrivals = self.ixd, self.iyt, self.iw, self.arrivals
        for kk in range(n):
            k = c0 + kk
            r = k % sps
            if r == 0:
                self._sample(k, rho[kk], np.take(W_u[kk], f_inv, axis=1, mode="clip"))
                self._period(k)
            p, z = self.pieces[r]
            if p.size:
                s[ixd:iyt, p] = z
            ev = arrivals.get(k)
            if ev is not None:
                s[ixd:iw, ev[0]] = ev[1]
            if nv == 2:
                np.multiply(v, a1[kk], out=av)
            wk[:] = w[kk : kk + 2]
            np.matmul(M, s, out=P)
            X[kk] = x
            xt[:] = P[4 : 4 + nc]
            uf = UF[kk]
            np.multiply(P[4 + nc], rho[kk], out=uf)
            np.multiply(Gu, uf, out=x)
            x += P[:4]

    def run_chunk_shared(
        self,
        c0: int,
        rho: np.ndarray,
        W: np.ndarray,
        w: np.ndarray,
        Ms: np.ndarray,
        OUT: np.ndarray,
    ) -> None:
        """run_chunk for loops that share rho(t): rho (n,) and its vertex weights W (n, nv)
        (of the chunk's steps c0 .. c0 + n - 1), road rates w (n + 1, B) m/s; Ms (n, ., ns)
        and OUT (n + 1, 4 + nc + 2, B) are work space.  On return OUT[kk, :4] = x[c0 + kk]
        for kk = 0 .. n, OUT[kk + 1, -2] = uf[c0 + kk] and OUT[kk + 1, -1] the body
        acceleration C1[0] x + D1[0] uf of step c0 + kk (OUT[0, :4] must hold x[c0])."""
        n, nc, sps, ir = rho.shape[0], self.nc, self.sps, self.ir
        s = self.s
        K, Df = self.dd.blend(rho)  # as sim.simulate: (n, nc, 2 nc + ny), (n, nc)
        Ms[:n, :4, 4 : 4 + nc] = (rho[:, None, None] * self.plant.Gu[None, :, None]) * Df[
            :, None, :
        ]
        Ms[:n, 4 : 4 + nc, 4:ir] = K
        rDf = rho[:, None] * Df
        Ms[:n, 4 + nc, 4 : 4 + nc] = rDf
        Ms[:n, 5 + nc, 4 : 4 + nc] = self.plant.D1[0] * rDf
        state, wk = s[: 4 + nc], s[ir:]
        ixd, iyt, iw, arrivals = self.ixd, self.iyt, self.iw, self.arrivals
        Wk = W[:, :, None]  # (n, nv, 1): the same weights for every loop
        for kk in range(n):
            k = c0 + kk
            r = k % sps
            if r == 0:
                self._sample(k, float(rho[kk]), Wk[kk])
                self._period(k)
            p, z = self.pieces[r]
            if p.size:
                s[ixd:iyt, p] = z
            ev = arrivals.get(k)
            if ev is not None:
                s[ixd:iw, ev[0]] = ev[1]
            wk[:] = w[kk : kk + 2]
            P = OUT[kk + 1]
            np.matmul(Ms[kk], s, out=P)
            state[:] = P[: 4 + nc]
