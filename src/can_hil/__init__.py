"""can-hil: networked, event-triggered, fault-tolerant active suspension HIL emulator.

The names a script needs (docs/api.md):

    load_scenario, load_controller   a scenario and a controller, by name or file
    simulate                         the offline closed loop -> SimResult
    design_comfort, synthesize       the comfort H2 design, the paper's Theorem 2
    certify                          the Wirtinger certificate of a controller -> CertResult
    run_emulation, read_run          the emulator on a CAN bus, and the run folder it wrote

Each name is imported on first use (`import can_hil` itself loads no numerical library).
"""

from __future__ import annotations

from can_hil.version import __version__

# `typing` costs more than the rest of `import can_hil`; type checkers read this block
TYPE_CHECKING = False
if TYPE_CHECKING:
    from typing import Any

    from can_hil.control.controller import Controller
    from can_hil.control.controller import load as load_controller
    from can_hil.design.certify.certificate import CertResult, certify
    from can_hil.design.synthesis.comfort import design as design_comfort
    from can_hil.design.synthesis.synthesize import DesignResult, synthesize
    from can_hil.emulator.orchestrator import RunFailed, run_emulation
    from can_hil.emulator.runfolder import RunFolder, read_run
    from can_hil.errors import DivergenceError, InputError
    from can_hil.model.scenario import Scenario
    from can_hil.model.scenario import load as load_scenario
    from can_hil.sim.simulate import SimResult, simulate

#: public name -> (module, attribute)
_WHERE: dict[str, tuple[str, str]] = {
    "load_scenario": ("can_hil.model.scenario", "load"),
    "load_controller": ("can_hil.control.controller", "load"),
    "simulate": ("can_hil.sim.simulate", "simulate"),
    "design_comfort": ("can_hil.design.synthesis.comfort", "design"),
    "synthesize": ("can_hil.design.synthesis.synthesize", "synthesize"),
    "certify": ("can_hil.design.certify.certificate", "certify"),
    "run_emulation": ("can_hil.emulator.orchestrator", "run_emulation"),
    "read_run": ("can_hil.emulator.runfolder", "read_run"),
    "Scenario": ("can_hil.model.scenario", "Scenario"),
    "Controller": ("can_hil.control.controller", "Controller"),
    "SimResult": ("can_hil.sim.simulate", "SimResult"),
    "CertResult": ("can_hil.design.certify.certificate", "CertResult"),
    "DesignResult": ("can_hil.design.synthesis.synthesize", "DesignResult"),
    "RunFolder": ("can_hil.emulator.runfolder", "RunFolder"),
    "RunFailed": ("can_hil.emulator.orchestrator", "RunFailed"),
    "InputError": ("can_hil.errors", "InputError"),
    "DivergenceError": ("can_hil.errors", "DivergenceError"),
}

__all__ = [
    "__version__",
    "load_scenario",
    "load_controller",
    "simulate",
    "design_comfort",
    "synthesize",
    "certify",
    "run_emulation",
    "read_run",
    "Scenario",
    "Controller",
    "SimResult",
    "CertResult",
    "DesignResult",
    "RunFolder",
    "RunFailed",
    "InputError",
    "DivergenceError",
]


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'can_hil' has no attribute {name!r}")
    from importlib import import_module

    module, attr = _WHERE[name]
    value = getattr(import_module(module), attr)
    globals()[name] = value  # once: the next lookup is an ordinary attribute
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
