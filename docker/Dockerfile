# can-hil ECUs as containers on the host's SocketCAN bus (vcan0 or a real adapter).
# Build from the repository root:  docker build -f docker/Dockerfile -t can-hil .
FROM python:3.11-slim
RUN apt-get update \
 && apt-get install -y --no-install-recommends can-utils iproute2 gcc libc6-dev \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/can-hil
COPY pyproject.toml README.md ./
COPY src ./src
COPY dbc ./dbc
COPY controllers ./controllers
COPY scenarios ./scenarios
RUN pip install --no-cache-dir .
ENV CAN_INTERFACE=socketcan CAN_CHANNEL=vcan0 CAN_HIL_DBC=/opt/can-hil/dbc/can_hil.dbc
ENTRYPOINT ["can-hil"]
CMD ["--help"]
