"""docker/: Docker cannot run here, so check that every compose service runs a valid
`can-hil` command, shares the host's network (SocketCAN) and IPC (rig I/O), and that
the Dockerfile copies what the package needs."""

from pathlib import Path

import pytest
import yaml

from can_hil.cli import build_parser
from can_hil.control.controller import BUILTINS

ROOT = Path(__file__).resolve().parent.parent
COMPOSE = yaml.safe_load((ROOT / "docker" / "compose.yaml").read_text())


@pytest.mark.parametrize("name", sorted(COMPOSE["services"]))
def test_service_runs_a_valid_can_hil_command(name):
    svc = COMPOSE["services"][name]
    args = build_parser().parse_args(svc["command"])  # exits (SystemExit) if invalid
    assert args.command == "ecu" and callable(args.func)
    assert svc["network_mode"] == "host" and svc["ipc"] == "host"
    assert svc["environment"]["CAN_CHANNEL"] == "vcan0"
    if name in ("rig", "sensor", "actuator"):
        assert args.shm == "canhil-io"
    if getattr(args, "controller", None) not in (None, *BUILTINS):
        assert (ROOT / args.controller).is_file()


def test_three_ecus_and_the_rig_are_services():
    roles = {build_parser().parse_args(s["command"]).role for s in COMPOSE["services"].values()}
    assert {"rig", "sensor", "shaper", "actuator"} <= roles


def test_dockerfile_copies_package_inputs():
    text = (ROOT / "docker" / "Dockerfile").read_text()
    for path in ("pyproject.toml", "src", "dbc"):
        assert f"COPY {path}" in text
        assert (ROOT / path).exists()
    assert 'ENTRYPOINT ["can-hil"]' in text
