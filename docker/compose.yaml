# minisim as a compose deployment: one Zenoh router, one container per service.
# Every service connects to the router by explicit endpoint and listens on its own container address,
# so gossip can give peers direct links. Each issue that adds a service adds its container here.
#
#   docker compose -f docker/compose.yaml up --build
#
name: minisim

x-service: &service
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: minisim:latest
  restart: "no"
  depends_on: [zenoh]
  volumes:
    - minisim-data:/data
  environment:
    RUST_LOG: "warn"

services:
  zenoh:
    image: eclipse/zenoh:1.10.0
    command: ["--config", "/etc/zenoh/router.json5"]
    volumes:
      - ./zenoh-router.json5:/etc/zenoh/router.json5:ro
    ports:
      # this machine only: an open router lets anyone on the lab network put setpoints and e-stop releases. To let
      # lab machines in, run the router and the services with --secure (README, "Security"): mutual TLS and access
      # control by certificate, then publish tls on the lab interface
      - "127.0.0.1:7447:7447"

  recorder:
    <<: *service
    command: ["minisim", "record", "/data/recording.mcap",
              "--connect", "tcp/zenoh:7447", "--listen", "tcp/0.0.0.0:0"]

  traffic:
    <<: *service
    command: ["minisim-traffic", "--scenario", "platoon",
              "--connect", "tcp/zenoh:7447", "--listen", "tcp/0.0.0.0:0"]

  vehicle:
    <<: *service
    command: ["minisim-vehicle", "--transmission", "automatic",
              "--connect", "tcp/zenoh:7447", "--listen", "tcp/0.0.0.0:0"]

  driver:
    <<: *service
    command: ["minisim-driver", "--profile", "normal",
              "--connect", "tcp/zenoh:7447", "--listen", "tcp/0.0.0.0:0"]

  cueing:
    <<: *service
    command: ["minisim-cueing", "--algorithm", "classical",
              "--connect", "tcp/zenoh:7447", "--listen", "tcp/0.0.0.0:0"]

  seat:
    <<: *service
    command: ["minisim-seat", "--condition", "full", "--part", "seat",
              "--connect", "tcp/zenoh:7447", "--listen", "tcp/0.0.0.0:0"]

  haptics:
    <<: *service
    command: ["minisim-haptics",
              "--connect", "tcp/zenoh:7447", "--listen", "tcp/0.0.0.0:0"]

  # The CANopen master and the safety envelope. With real drives: run this container on the machine wired to
  # the CAN bus with `network_mode: host`, `--can-interface socketcan --can-channel can0`, and drop `drives`.
  gateway_can:
    <<: *service
    command: ["minisim-gateway-can", "--can-interface", "udp_multicast",
              "--connect", "tcp/zenoh:7447", "--listen", "tcp/0.0.0.0:0"]

  # The drive emulator shares the gateway's network namespace: its emulated CAN bus (UDP multicast) then stays
  # on that namespace's own interfaces, as on one machine (multicast does not cross Docker bridges).
  drives:
    <<: *service
    network_mode: "service:gateway_can"
    depends_on: [zenoh, gateway_can]
    command: ["minisim-drives", "--can-interface", "udp_multicast",
              "--connect", "tcp/zenoh:7447", "--listen", "tcp/0.0.0.0:0"]

  # The driver's view, dashboard and sound for any browser of the lab: http://<this host>:8080/?view=center
  # (left, right for the three projectors). It only watches; a desk that drives needs --driver-input.
  audio_visual:
    <<: *service
    ports:
      - "8080:8080"
    command: ["minisim-av", "--page-dir", "/opt/minisim/page", "--http-port", "8080", "--condition", "full",
              "--connect", "tcp/zenoh:7447", "--listen", "tcp/0.0.0.0:0"]

volumes:
  minisim-data:
