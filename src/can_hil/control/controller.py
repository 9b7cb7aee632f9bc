"""Controllers as data: the versioned controller file and the retarded DOFC.

A controller file (JSON, format "can-hil-controller", version 1) holds the
polytope vertex matrices of the retarded DOFC of eq. 8,

    dxt/dt = Af xt(t) + Bf xt(t - eta(t)) + Cf ytilde(t),   u = Df xt(t),

one set per vertex (vertex j at rho = vertices[j].rho; with two vertices the
weights are eq. 49), plus the trigger (eps, Omega), the network bounds
(h, tau_m, tau_M in s) and the H-infinity level gamma with its source.
A single vertex is a non-fault-tolerant controller (gains independent of rho).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from can_hil.errors import InputError
from can_hil.model.fault import check_rho_bounds, vertex_weights

FORMAT = "can-hil-controller"
VERSION = 1
BUILTINS = ("paper", "comfort", "comfort-sampled", "passive")
#: The controller `can-hil run` uses when none is named: the best controller certified
#: over the whole rho range (controllers/README.md): a copy of
#: controllers/comfort-sampled-r4.json made by `can-hil design --cert-method sampled
#: --cert-gamma 100` (the sampled certificate of the 1 ms loop, every rho).  `comfort`
#: (controllers/comfort-slow.json) is the best one the Wirtinger certificate covers.
DEFAULT = "comfort-sampled"
#: The full vehicle's default (`--vehicle full`, `[vehicle] model = "full"`): `paper`.
#: The comfort designs were made for the quarter car's parameters; on the 7-DOF car's
#: corners `comfort-sampled` is unstable (scenarios/vehicle-bump-both.toml, seed 0: heave
#: RMS 3.72 m/s^2 against passive 0.39 and paper 0.32).
DEFAULT_FULL = "paper"


def default_for(full: bool) -> str:
    """The built-in controller a command uses when none is named: DEFAULT on the quarter
    car, DEFAULT_FULL on the full vehicle."""
    return DEFAULT_FULL if full else DEFAULT
# Largest magnitude accepted in a controller matrix (the paper's gains stay below 1e4):
# beyond it the product of two entries overflows double precision, so the numbers
# become inf/NaN before any check of the loop could say why.
MAX_ENTRY = 1e150
MAX_FILE_BYTES = 16 * 2**20


@dataclass(frozen=True)
class Vertex:
    rho: float
    Af: np.ndarray  # (nc, nc)
    Bf: np.ndarray  # (nc, nc), gain on the delayed controller state
    Cf: np.ndarray  # (nc, ny)
    Df: np.ndarray  # (1, nc)


@dataclass(frozen=True)
class Trigger:
    eps: float
    Omega: np.ndarray  # (ny, ny), symmetric positive definite


@dataclass(frozen=True)
class Network:
    h: float  # s, sampling period
    tau_m: float  # s, delay lower bound
    tau_M: float  # s, delay upper bound


@dataclass(frozen=True)
class Controller:
    name: str
    vertices: tuple[Vertex, ...]
    rho_bounds: tuple[float, float]
    trigger: Trigger
    network: Network
    gamma: float | None = None
    gamma_source: str = ""
    description: str = ""
    plant: dict[str, float] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def nc(self) -> int:
        return self.vertices[0].Af.shape[0]

    @property
    def fault_tolerant(self) -> bool:
        return len(self.vertices) > 1

    def weights(self, rho: np.ndarray | float) -> np.ndarray:
        """Vertex weights, shape rho.shape + (n_vertices,)."""
        if len(self.vertices) == 1:
            return np.ones(np.shape(rho) + (1,))
        w = vertex_weights(rho, *self.rho_bounds)
        # eq. 49 puts vertex 1 at rho_max; honour the file's own vertex order
        return w if self.vertices[0].rho >= self.vertices[1].rho else w[..., ::-1]

    def at(self, rho: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Interpolated (Af, Bf, Cf, Df) at rho (eq. 19)."""
        w = self.weights(rho)
        return tuple(
            sum(wi * getattr(v, k) for wi, v in zip(w, self.vertices, strict=True))
            for k in ("Af", "Bf", "Cf", "Df")
        )

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "format": FORMAT,
            "version": VERSION,
            "name": self.name,
            "description": self.description,
            "rho_bounds": list(self.rho_bounds),
            "vertices": [
                {"rho": v.rho, **{k: getattr(v, k).tolist() for k in ("Af", "Bf", "Cf", "Df")}}
                for v in self.vertices
            ],
            "trigger": {"eps": self.trigger.eps, "Omega": self.trigger.Omega.tolist()},
            "network": {
                "h": self.network.h,
                "tau_m": self.network.tau_m,
                "tau_M": self.network.tau_M,
            },
            "gamma": self.gamma,
            "gamma_source": self.gamma_source,
            "plant": self.plant,
        }
        d.update(self.extra)
        return d

    def sha256(self) -> str:
        """Hash of the canonical JSON, to tie generated artefacts to their source."""
        blob = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":")).encode()
        return hashlib.sha256(blob).hexdigest()

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")


MAX_PERIOD_S = 10.0  # h and tau_M: a suspension loop samples in ms, not minutes


def check_network(h: float, tau_m: float, tau_M: float) -> None:
    if not (math.isfinite(h) and 0 < h <= MAX_PERIOD_S):
        raise InputError(f"sampling period h must be in (0, {MAX_PERIOD_S:g}] s, got {h}")
    if math.isfinite(tau_M) and tau_M > MAX_PERIOD_S:
        raise InputError(f"tau_M must be <= {MAX_PERIOD_S:g} s, got {tau_M}")
    if not (math.isfinite(tau_m) and tau_m >= 0):
        raise InputError(f"tau_m must be >= 0 s, got {tau_m}")
    if not (math.isfinite(tau_M) and tau_M >= tau_m):
        raise InputError(f"tau_M must be >= tau_m: got tau_m={tau_m} s, tau_M={tau_M} s")


def check_trigger(eps: float, Omega: np.ndarray, ny: int = 2) -> None:
    if not (math.isfinite(eps) and eps >= 0):
        raise InputError(f"trigger eps must be >= 0, got {eps}")
    if Omega.shape != (ny, ny) or not np.all(np.isfinite(Omega)):
        raise InputError(f"trigger Omega must be a finite {ny}x{ny} matrix")
    if not np.allclose(Omega, Omega.T, rtol=1e-9, atol=1e-12):
        raise InputError("trigger Omega must be symmetric")
    if np.linalg.eigvalsh(Omega).min() <= 0:
        raise InputError("trigger Omega must be positive definite")


def _matrix(obj: Any, where: str, shape: tuple[int, int]) -> np.ndarray:
    if not (isinstance(obj, list) and all(isinstance(r, list) for r in obj)) or any(
        isinstance(x, bool) or not isinstance(x, int | float) for r in obj for x in r
    ):
        raise InputError(f"{where}: not a numeric matrix (a list of lists of numbers)")
    try:
        m = np.array(obj, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{where}: not a numeric matrix") from None
    if m.shape != shape:
        raise InputError(f"{where}: shape {m.shape}, expected {shape}")
    if not np.all(np.isfinite(m)):
        raise InputError(f"{where}: contains non-finite numbers")
    if np.max(np.abs(m), initial=0.0) > MAX_ENTRY:
        raise InputError(f"{where}: entry of magnitude {np.max(np.abs(m)):.3g} > {MAX_ENTRY:g}")
    return m


def _float(obj: Any, where: str) -> float:
    """A JSON number (not a bool, not a string), finite, else InputError naming `where`."""
    if isinstance(obj, bool) or not isinstance(obj, int | float):
        raise InputError(f"{where} must be a number, got {str(obj)[:40]!r}")
    try:
        f = float(obj)
    except OverflowError:
        raise InputError(f"{where} is out of range") from None
    if not math.isfinite(f):
        raise InputError(f"{where} is not finite")
    return f


def _table(obj: Any, where: str) -> dict[str, Any]:
    if not isinstance(obj, dict):
        raise InputError(f"{where} must be a JSON object")
    return obj


def from_dict(d: dict[str, Any], source: str = "<dict>", ny: int = 2) -> Controller:
    """Validate and build a Controller; every defect is a one-line InputError."""
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise InputError(f"{source}: not a can-hil controller file (format != {FORMAT!r})")
    if d.get("version") != VERSION:
        raise InputError(f"{source}: unsupported controller file version {d.get('version')!r}")
    try:
        verts_in = d["vertices"]
        if not isinstance(verts_in, list) or len(verts_in) not in (1, 2):
            raise InputError(f"{source}: 'vertices' must be a list of 1 or 2 vertices")
        af0 = _table(verts_in[0], f"{source}: vertices[0]")["Af"]
        try:
            nc = np.shape(af0)[0] if np.ndim(af0) == 2 else -1
        except (ValueError, RecursionError):
            nc = -1
        if nc < 1:
            raise InputError(f"{source}: vertices[0].Af must be a square matrix")
        verts = []
        for j, v in enumerate(verts_in):
            w = f"{source}: vertices[{j}]"
            _table(v, w)
            rho = _float(v["rho"], f"{w}.rho")
            verts.append(
                Vertex(
                    rho=rho,
                    Af=_matrix(v["Af"], f"{w}.Af", (nc, nc)),
                    Bf=_matrix(v["Bf"], f"{w}.Bf", (nc, nc)),
                    Cf=_matrix(v["Cf"], f"{w}.Cf", (nc, ny)),
                    Df=_matrix(v["Df"], f"{w}.Df", (1, nc)),
                )
            )
        rb = d["rho_bounds"]
        if not isinstance(rb, list) or len(rb) != 2:
            raise InputError(f"{source}: rho_bounds must be a list [rho_min, rho_max]")
        lo, hi = (_float(x, f"{source}: rho_bounds") for x in rb)
        check_rho_bounds(lo, hi)
        if len(verts) == 2 and sorted(v.rho for v in verts) != [lo, hi]:
            raise InputError(f"{source}: vertex rho values must equal rho_bounds [{lo}, {hi}]")
        t = _table(d["trigger"], f"{source}: trigger")
        trig = Trigger(
            _float(t["eps"], f"{source}: trigger.eps"),
            _matrix(t["Omega"], f"{source}: trigger.Omega", (ny, ny)),
        )
        check_trigger(trig.eps, trig.Omega, ny)
        n = _table(d["network"], f"{source}: network")
        net = Network(*(_float(n[k], f"{source}: network.{k}") for k in ("h", "tau_m", "tau_M")))
        check_network(net.h, net.tau_m, net.tau_M)
        gamma = d.get("gamma")
        if gamma is not None and not _float(gamma, f"{source}: gamma") > 0:
            raise InputError(f"{source}: gamma must be a positive number or null")
    except KeyError as exc:
        raise InputError(f"{source}: missing field {exc}") from None
    except (TypeError, ValueError, IndexError, OverflowError) as exc:
        if isinstance(exc, InputError):
            if str(exc).startswith(source):
                raise
            raise InputError(f"{source}: {exc}") from None
        raise InputError(f"{source}: malformed field ({exc})") from None
    except RecursionError:
        raise InputError(f"{source}: a field is nested too deeply") from None
    plant = d.get("plant", {})
    if not isinstance(plant, dict):
        raise InputError(f"{source}: 'plant' must be a table of parameters")
    known = {"format", "version", "name", "description", "rho_bounds", "vertices", "trigger"}
    known |= {"network", "gamma", "gamma_source", "plant"}
    return Controller(
        name=str(d.get("name", Path(source).stem)),
        vertices=tuple(verts),
        rho_bounds=(lo, hi),
        trigger=trig,
        network=net,
        gamma=None if gamma is None else float(gamma),
        gamma_source=str(d.get("gamma_source", "")),
        description=str(d.get("description", "")),
        plant=dict(plant),
        extra={k: v for k, v in d.items() if k not in known},
    )


def load(spec: str | Path) -> Controller | None:
    """Load 'paper' (eq. 51), 'comfort' (the Wirtinger-certified comfort design),
    'comfort-sampled' (DEFAULT, certified by the sampled certificate), 'passive' (returns
    None: u = 0) or a controller file path."""
    s = str(spec)
    if s == "passive":
        return None
    if s in ("paper", "comfort", "comfort-sampled"):
        text = resources.files("can_hil").joinpath(f"data/{s}.json").read_text()
        return from_dict(json.loads(text), s)
    p = Path(s)
    if not p.is_file():
        raise InputError(
            f"unknown controller {s!r}: use paper, comfort, comfort-sampled, passive or a "
            "controller file path"
        )
    return from_dict(read_json(p), str(p))


def read_json(p: Path) -> Any:
    """A JSON file's value; bad bytes, bad JSON, NaN tokens or deep nesting are InputErrors."""
    if p.stat().st_size > MAX_FILE_BYTES:
        raise InputError(f"{p}: larger than {MAX_FILE_BYTES // 2**20} MiB")
    raw = p.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(
            f"{p}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start})"
        ) from None

    def _no_constant(name: str) -> Any:
        raise InputError(f"{p}: non-finite number {name} (not valid JSON)")

    try:
        return json.loads(text, parse_constant=_no_constant)
    except json.JSONDecodeError as exc:
        raise InputError(f"{p}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    except RecursionError:
        raise InputError(f"{p}: JSON nested too deeply") from None
