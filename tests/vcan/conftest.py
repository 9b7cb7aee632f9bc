"""Registers the vcan plugin (tests/vcan/plugin.py) for this pytest session.

The plugin is loaded by file path under one fixed module name, so it is the
same object whether this conftest is imported as ``tests.vcan.conftest`` or
``vcan.conftest``, and whether or not a root conftest registered it first.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

_MODULE = "can_hil_vcan_plugin"


def _plugin_module():
    mod = sys.modules.get(_MODULE)
    if mod is None:
        spec = importlib.util.spec_from_file_location(
            _MODULE, Path(__file__).with_name("plugin.py")
        )
        mod = importlib.util.module_from_spec(spec)
        sys.modules[_MODULE] = mod
        spec.loader.exec_module(mod)
    return mod


def pytest_configure(config):
    _plugin_module().register(config)
