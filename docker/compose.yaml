# The rig and the three ECUs as containers sharing the host's vcan0.
#   sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0
#   docker compose -f docker/compose.yaml up --build
#   candump -ta vcan0            # on the host, in another terminal
#   docker compose -f docker/compose.yaml run --rm bench   # records ./runs/compose/bus.log
#   (type `start`, wait 10 s, type `stop`)
# network_mode host: SocketCAN interfaces live in the host's network namespace.
# ipc host: the rig I/O block (/dev/shm/canhil-io) is shared by rig, sensor and actuator.
x-ecu: &ecu
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: can-hil:latest
  network_mode: host
  ipc: host
  environment:
    CAN_INTERFACE: socketcan
    CAN_CHANNEL: vcan0
  volumes:
    - ../runs/compose:/runs

services:
  rig:
    <<: *ecu
    command: ["ecu", "rig", "--scenario", "bump", "--shm", "canhil-io", "--out", "/runs"]
  sensor:
    <<: *ecu
    depends_on: [rig]
    command: ["ecu", "sensor", "--scenario", "bump", "--controller", "comfort-sampled",
              "--shm", "canhil-io", "--out", "/runs"]
  shaper:
    <<: *ecu
    command: ["ecu", "shaper", "--controller", "comfort-sampled", "--seed", "0", "--duration", "10",
              "--out", "/runs"]
  actuator:
    <<: *ecu
    depends_on: [rig]
    command: ["ecu", "actuator", "--scenario", "bump", "--controller", "comfort-sampled",
              "--shm", "canhil-io", "--law", "numpy", "--out", "/runs"]
  bench:
    <<: *ecu
    profiles: ["bench"]
    stdin_open: true
    command: ["ecu", "bench", "--log", "/runs/bus.log", "--run-id", "1"]
