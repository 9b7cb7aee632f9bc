"""Nonlinear full-vehicle ride model: 7 DOF (heave, pitch, roll + four wheels).

Coordinates (SI: m, rad, s, kg, N), all measured from static equilibrium:

- body: z heave at the centre of gravity (CG, up +), theta pitch (nose up +),
  phi roll (left side up +);
- wheels zu[i], corners i = 0..3 = FL, FR, RL, RR at x = (+a, +a, -b, -b)
  (ahead of the CG +) and y = (+tf/2, -tf/2, +tr/2, -tr/2) (left +).

State s (14,) = [z, theta, phi, zu0..zu3, dz, dtheta, dphi, dzu0..dzu3].
The body at corner i is zs[i] = z + x[i] theta + y[i] phi (small angles),
T = [1, x, y] (4, 3).  Per corner, with the deflection d = zs - zu
(extension +) and its rate dd:

    F_body[i] = -(ks d + ks3 d^3) - F_stop(d) - c(dd) dd + uf[i]       (N, on the body, up +)
    F_stop(d) = k_stop (max(d - rebound_free, 0) - max(-d - bump_free, 0))
    c(dd)     = c_rebound if dd > 0 else c_compression
    F_tyre[i] = max(F0[i] + kt (zr[i] - zu[i]) + ct (w[i] - dzu[i]), 0)   (lift-off: never pulls)
    M ddz = sum F_body,   Iy ddtheta = sum x F_body,   Ix ddphi = sum y F_body
    mu[i] ddzu[i] = -F_body[i] + F_tyre[i] - F0[i]

F0[i] = (ms[i] + mu[i]) g is the static tyre load, ms[i] the corner's static
share of the sprung mass (front M b / (2 (a + b)), rear M a / (2 (a + b)); CG on
the centre line).  The spring preloads and gravity cancel in this
equilibrium-relative form, except through the tyre's clip at 0, which is why
F0 appears there.  With everything linear and no lift-off each corner has
exactly the terms of the quarter car of plant.py (rows 3-4 of A).

Parameters: the linear passenger-car set of H. Chen and K.-H. Guo,
"Constrained H-infinity control of active suspensions: an LMI approach",
IEEE Trans. Control Syst. Technol. 13(3), 412-421 (2005), Table I (a set
reused by much of the full-car active-suspension literature):
M = 1500 kg, Iy (pitch) = 2160 kg m^2, Ix (roll) = 460 kg m^2,
mu = 59 kg, ks = 35 kN/m, cs = 1000 Ns/m, kt = 190 kN/m (front = rear),
a = 1.4 m, b = 1.7 m, track 1.5 m.  These values were entered from that table
as we know it (no copy of the paper is on this machine): check them against
it before quoting them.  The set has no tyre damping (ct = 0) and nothing
nonlinear; the cubic spring term, the bump stops, the damper asymmetry
(rebound 1200 / compression 800 Ns/m, mean 1000 as the set) are OUR choices,
typical of passenger cars, not published values.

Compared with the paper's quarter car (Table 1 of the MSSP paper: ms 411 kg,
mu 80 kg, ks 153 kN/m, kt 230 kN/m, cs 6000 Ns/m): the front corner's sprung
share here is 1500 * 1.7 / 3.1 / 2 = 411.3 kg, the paper's ms; the rear's is
338.7 kg; mu 59 vs 80 kg, kt 190 vs 230 kN/m, but ks 35 vs 153 kN/m and cs 1000
vs 6000 Ns/m: the paper's corner is 4.4 times stiffer (body mode 3.1 Hz there,
1.47 Hz front here, a typical car).  The controllers were designed on the
paper's quarter car, as the paper's were for its CarSim vehicle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

import numpy as np

from can_hil.errors import InputError
from can_hil.model.plant import G, QuarterCar

CORNERS = ("FL", "FR", "RL", "RR")


def corner_seeds(seed: int) -> list[int]:
    """Delay seeds of the four corners, derived from the scenario seed."""
    return [int(np.random.SeedSequence([seed, j]).generate_state(1)[0]) for j in range(4)]


NQ = 7  # generalized coordinates


@dataclass(frozen=True)
class Suspension:
    """One axle's corner: wheel, spring, bump stops, damper, tyre (SI units)."""

    mu: float = 59.0  # kg, unsprung mass
    ks: float = 35000.0  # N/m, spring (linear term)
    ks3: float = 2.8e6  # N/m^3, cubic term (+20 % stiffness at 50 mm)
    bump_free: float = 0.07  # m, compression travel before the bump stop
    rebound_free: float = 0.08  # m, extension travel before the rebound stop
    k_stop: float = 350000.0  # N/m, bump/rebound stop stiffness beyond the free travel
    c_rebound: float = 1200.0  # Ns/m, damping while extending (dd > 0)
    c_compression: float = 800.0  # Ns/m, damping while compressing (dd < 0)
    kt: float = 190000.0  # N/m, tyre stiffness
    ct: float = 0.0  # Ns/m, tyre damping

    def __post_init__(self) -> None:
        _check(self, "suspension", positive=("mu", "ks", "kt", "bump_free", "rebound_free"))

    def linear(self) -> Suspension:
        """Linear spring, no stops, symmetric damping (the mean of the two coefficients)."""
        c = 0.5 * (self.c_rebound + self.c_compression)
        return replace(self, ks3=0.0, k_stop=0.0, c_rebound=c, c_compression=c)


@dataclass(frozen=True)
class Vehicle:
    """Sprung body, geometry, both axles' corners and the actuators (SI units).

    force_limit: |applied force| <= this (N); math.inf = no saturation.
    lag_hz: first-order actuator bandwidth (Hz); math.inf = no lag.
    liftoff: the tyre force is clipped at 0 (False: a linear tyre that can pull).
    """

    m: float = 1500.0  # kg, sprung mass
    Iy: float = 2160.0  # kg m^2, pitch inertia
    Ix: float = 460.0  # kg m^2, roll inertia
    a: float = 1.4  # m, CG to front axle
    b: float = 1.7  # m, CG to rear axle
    track_f: float = 1.5  # m
    track_r: float = 1.5  # m
    front: Suspension = field(default_factory=Suspension)
    rear: Suspension = field(default_factory=Suspension)
    force_limit: float = 3000.0  # N
    lag_hz: float = math.inf  # Hz
    liftoff: bool = True

    def __post_init__(self) -> None:
        _check(
            self,
            "vehicle",
            positive=("m", "Iy", "Ix", "a", "b", "track_f", "track_r", "force_limit", "lag_hz"),
        )
        if not isinstance(self.liftoff, bool):
            raise InputError(f"vehicle parameter liftoff must be true or false, got {self.liftoff}")
        for name in ("front", "rear"):
            if not isinstance(getattr(self, name), Suspension):
                raise InputError(f"vehicle parameter {name} must be a suspension table")

    @property
    def wheelbase(self) -> float:
        return self.a + self.b

    def linear(self) -> Vehicle:
        """Every nonlinearity off: linear corners, no saturation, no lag, tyres that can pull."""
        return replace(
            self,
            front=self.front.linear(),
            rear=self.rear.linear(),
            force_limit=math.inf,
            lag_hz=math.inf,
            liftoff=False,
        )

    @classmethod
    def from_quarter_car(cls, qc: QuarterCar, a: float = 1.5, track: float = 1.5) -> Vehicle:
        """Four identical linear quarter cars under one body that can only heave.

        M = 4 ms, a = b, and the inertias Iy = M a^2, Ix = M (track/2)^2 of four
        point masses ms at the corners: with the same road under every wheel at
        once, every corner is then the quarter car qc exactly."""
        s = Suspension(
            mu=qc.mu, ks=qc.ks, ks3=0.0, k_stop=0.0, c_rebound=qc.cs, c_compression=qc.cs,
            kt=qc.kt, ct=qc.ct,
        )  # fmt: skip
        m = 4 * qc.ms
        return cls(
            m=m, Iy=m * a * a, Ix=m * (track / 2) ** 2, a=a, b=a, track_f=track,
            track_r=track, front=s, rear=s, force_limit=math.inf, lag_hz=math.inf,
            liftoff=False,
        )  # fmt: skip


PRESETS = ("chen-guo", "paper-corners")


def preset(name: str) -> Vehicle:
    """A named parameter set.

    chen-guo: the default Vehicle() (Chen and Guo 2005, plus our nonlinearities).
    paper-corners: the same body and geometry (so the front corners carry
    411.3 kg, Table 1's ms) on the MSSP paper's Table 1 corners (mu 80 kg,
    ks 153 kN/m, cs 6000 Ns/m, kt 230 kN/m, ct 14.6 Ns/m) at both axles, with
    the same kind of nonlinearity scaled to them (cubic +20 % at 50 mm, stops
    10 ks beyond 70/80 mm, rebound/compression 1.2/0.8 of cs): the vehicle the
    controllers were designed for, corner by corner.
    """
    if name == "chen-guo":
        return Vehicle()
    if name == "paper-corners":
        q = QuarterCar()
        c = Suspension(
            mu=q.mu, ks=q.ks, ks3=0.2 * q.ks / 0.05**2, k_stop=10 * q.ks,
            c_rebound=1.2 * q.cs, c_compression=0.8 * q.cs, kt=q.kt, ct=q.ct,
        )  # fmt: skip
        return Vehicle(front=c, rear=c)
    raise InputError(f"vehicle preset must be one of {PRESETS}, got {name!r}")


def _check(obj: object, what: str, positive: tuple[str, ...]) -> None:
    """Every numeric field finite (inf allowed for limits) and >= 0; `positive` ones > 0."""
    for f in fields(obj):  # type: ignore[arg-type]
        v = getattr(obj, f.name)
        if f.name in ("front", "rear", "liftoff"):
            continue
        inf_ok = f.name in ("force_limit", "lag_hz", "bump_free", "rebound_free")
        if isinstance(v, bool) or not isinstance(v, int | float) or math.isnan(v):
            raise InputError(f"{what} parameter {f.name} must be a number, got {v!r}")
        if math.isinf(v) and not (inf_ok and v > 0):
            raise InputError(f"{what} parameter {f.name} must be finite, got {v!r}")
        if f.name in positive and not v > 0:
            raise InputError(f"{what} parameter {f.name} must be > 0, got {v}")
        if v < 0:
            raise InputError(f"{what} parameter {f.name} must be >= 0, got {v}")


@dataclass(frozen=True)
class Arrays:
    """The per-corner parameters as arrays (4,), plus geometry, for the integrator."""

    T: np.ndarray  # (4, 3) body coordinates -> corner heights [1, x, y]
    x: np.ndarray  # (4,) m, longitudinal position of each corner (ahead +)
    inv_body: np.ndarray  # (3,) 1/M, 1/Iy, 1/Ix
    ms: np.ndarray  # (4,) kg, static sprung share
    mu: np.ndarray
    ks: np.ndarray
    ks3: np.ndarray
    bump_free: np.ndarray
    rebound_free: np.ndarray
    k_stop: np.ndarray
    c_reb: np.ndarray
    c_comp: np.ndarray
    kt: np.ndarray
    ct: np.ndarray
    F0: np.ndarray  # (4,) N, static tyre load
    liftoff: bool
    symmetric: bool  # c_reb == c_comp at every corner


def arrays(p: Vehicle) -> Arrays:
    x = np.array([p.a, p.a, -p.b, -p.b])
    y = np.array([p.track_f, -p.track_f, p.track_r, -p.track_r]) / 2
    T = np.column_stack([np.ones(4), x, y])
    ms = p.m * np.array([p.b, p.b, p.a, p.a]) / (2 * p.wheelbase)
    c = [p.front, p.front, p.rear, p.rear]

    def col(k: str) -> np.ndarray:
        return np.array([getattr(s, k) for s in c], dtype=float)

    mu = col("mu")
    return Arrays(
        T=T, x=x, inv_body=1.0 / np.array([p.m, p.Iy, p.Ix]), ms=ms, mu=mu, ks=col("ks"),
        ks3=col("ks3"), bump_free=col("bump_free"), rebound_free=col("rebound_free"),
        k_stop=col("k_stop"), c_reb=col("c_rebound"), c_comp=col("c_compression"),
        kt=col("kt"), ct=col("ct"), F0=(ms + mu) * G, liftoff=p.liftoff,
        symmetric=bool(np.all(col("c_rebound") == col("c_compression"))),
    )  # fmt: skip


def suspension_force(P: Arrays, d: np.ndarray, dd: np.ndarray) -> np.ndarray:
    """Spring + stops + damper force (4,) N that the suspension pulls the body down with.

    d, dd: deflection (m) and its rate (m/s), shape (4,)."""
    stop = d - np.clip(d, -P.bump_free, P.rebound_free)  # travel beyond the free range
    c = P.c_reb if P.symmetric else np.where(dd > 0, P.c_reb, P.c_comp)
    return d * (P.ks + P.ks3 * d * d) + P.k_stop * stop + c * dd


def tyre_force(P: Arrays, zu: np.ndarray, vu: np.ndarray, zr: np.ndarray, w: np.ndarray):
    """Vertical tyre force (4,) N on each wheel, up +, >= 0 when lift-off is modelled."""
    f = P.F0 + P.kt * (zr - zu) + P.ct * (w - vu)
    return np.maximum(f, 0.0) if P.liftoff else f


def derivative(P: Arrays, s: np.ndarray, uf: np.ndarray, zr: np.ndarray, w: np.ndarray):
    """(ds/dt (14,), corner body accelerations (4,) m/s^2, tyre forces (4,) N).

    s: state (14,); uf: applied actuator forces (4,) N; zr, w: road height (m)
    and rate (m/s) under each wheel (4,)."""
    qv = s.reshape(2, NQ)
    rel = qv[:, :3] @ P.T.T - qv[:, 3:]  # (2, 4): deflection and its rate
    fb = uf - suspension_force(P, rel[0], rel[1])
    ft = tyre_force(P, qv[0, 3:], qv[1, 3:], zr, w)
    acc_body = P.inv_body * (fb @ P.T)
    ds = np.empty(2 * NQ)
    ds[:NQ] = qv[1]
    ds[NQ : NQ + 3] = acc_body
    ds[NQ + 3 :] = (ft - P.F0 - fb) / P.mu
    return ds, P.T @ acc_body, ft


def rk4_step(
    P: Arrays,
    s: np.ndarray,
    uf: np.ndarray,
    dt: float,
    road0: tuple[np.ndarray, np.ndarray],
    road_mid: tuple[np.ndarray, np.ndarray],
    road1: tuple[np.ndarray, np.ndarray],
    k1: np.ndarray | None = None,
) -> np.ndarray:
    """Classical RK4 over one step dt (s) with the force uf held (ZOH); the road
    (zr, w) is evaluated at the step's start, middle and end.  k1: the derivative
    at s if already known."""
    if k1 is None:
        k1 = derivative(P, s, uf, *road0)[0]
    k2 = derivative(P, s + 0.5 * dt * k1, uf, *road_mid)[0]
    k3 = derivative(P, s + 0.5 * dt * k2, uf, *road_mid)[0]
    k4 = derivative(P, s + dt * k3, uf, *road1)[0]
    return s + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)


def energy(P: Arrays, s: np.ndarray, zr: np.ndarray | None = None) -> float:
    """Mechanical energy (J) relative to static equilibrium: kinetic + springs,
    stops and tyres (valid while no tyre has lifted off)."""
    q, v = s[:NQ], s[NQ:]
    body = 1.0 / P.inv_body
    kin = 0.5 * float(body @ v[:3] ** 2 + P.mu @ v[3:] ** 2)
    d = P.T @ q[:3] - q[3:]
    e_reb = np.maximum(d - P.rebound_free, 0.0)
    e_bump = np.maximum(-d - P.bump_free, 0.0)
    spring = P.ks * d**2 / 2 + P.ks3 * d**4 / 4 + P.k_stop * (e_reb**2 + e_bump**2) / 2
    zr = np.zeros(4) if zr is None else zr
    tyre = P.kt * (q[3:] - zr) ** 2 / 2
    return kin + float(spring.sum() + tyre.sum())


class Actuator:
    """Per-corner actuator: first-order lag on the demand, fault, saturation.

    The lag f (N) follows the commanded force u with time constant
    tau = 1 / (2 pi lag_hz); over a step with u held, the force is its exact
    mean over the step, fbar = u + (f - u) beta with beta = (tau/dt)(1 - e^{-dt/tau})
    (beta = 0 without lag, so fbar = u).  The applied force is
    uf = clip(rho fbar, -limit, limit): the fault scales what the actuator
    makes and no corner ever exceeds the limit.
    """

    def __init__(self, p: Vehicle, dt: float) -> None:
        self.limit = p.force_limit
        if math.isinf(p.lag_hz):
            self.decay, self.beta = 0.0, 0.0
        else:
            tau = 1.0 / (2 * math.pi * p.lag_hz)
            self.decay = math.exp(-dt / tau)
            self.beta = (tau / dt) * (1.0 - self.decay)
        self.f = np.zeros(4)

    def apply(self, u: np.ndarray, rho: np.ndarray) -> np.ndarray:
        """Applied force (4,) N over the step for the commands u (4,) N; advances the lag."""
        fbar = u + (self.f - u) * self.beta
        self.f = u + (self.f - u) * self.decay
        return np.clip(rho * fbar, -self.limit, self.limit)


def static_tyre_loads(p: Vehicle) -> np.ndarray:
    """F0 (4,) N: each corner's share of the total weight (m + 4 mu) g."""
    return arrays(p).F0
