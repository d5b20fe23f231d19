# The VFA SITL service as containers: `docker compose up` runs the seed study
# (scenarios/seed-fig1.toml) in real time through the real processes and links:
#
#   simulator (vfa-sim serve) <-- MAVLink 2, UDP 14560, signed --> flight-software (vfa-fsw run)
#        \                                                            /
#         `----- Zenoh (client mode) --> zenoh-router <-- Zenoh ------'
#                                            |
#                                        logger (vfa-ground log) --> volume vfa-logs (MCAP)
#
# The MAVLink signing key comes from the environment (or an .env file beside this file):
#   export VFA_MAVLINK_KEY=$(python3 -c 'import secrets; print(secrets.token_hex(32))')
# Ground commands from the host: `docker compose exec flight-software vfa-ground step az -1 --json`.
# Logs: `docker compose cp logger:/logs ./logs`, then `vfa-ground plot logs/<file>.mcap -o fig.png`.

name: vfa-sitl

x-zenoh-client: &zenoh-client
  VFA_ZENOH_MODE: client
  VFA_ZENOH_CONNECT: tcp/zenoh-router:7447
  VFA_ZENOH_CONNECT_TIMEOUT_MS: "30000"

# simulator, flight software and logger run the same image (Dockerfile); each says so, so that any
# one of them can be built or started alone
x-vfa-image: &vfa-image
  build: .
  image: vfa-sitl:local

services:
  zenoh-router:
    image: eclipse/zenoh:${VFA_ZENOH_ROUTER_VERSION:-1.10.1}
    command: ["-l", "tcp/0.0.0.0:7447", "--no-multicast-scouting", "--rest-http-port", "8000"]
    restart: unless-stopped
    healthcheck:
      test: ["CMD-SHELL", "wget -q -O /dev/null http://127.0.0.1:8000/@/*/router || exit 1"]
      interval: 5s
      timeout: 3s
      retries: 10
      start_period: 5s

  simulator:
    <<: *vfa-image
    command: ["vfa-sim", "serve", "--scenario", "/opt/vfa/scenarios/seed-fig1.toml",
              "--link", "udp:0.0.0.0:14560", "--realtime"]
    environment:
      <<: *zenoh-client
      VFA_MAVLINK_KEY: ${VFA_MAVLINK_KEY:?set VFA_MAVLINK_KEY to 64 hexadecimal digits (MAVLink 2 signing key)}
    depends_on:
      zenoh-router:
        condition: service_healthy
      # the seed's A_z steps are queued (timed by simulation time) before the run starts
      commander:
        condition: service_completed_successfully
    healthcheck:
      test: ["CMD", "vfa-ground", "echo", "vfa/sim/truth", "--count", "1", "--timeout", "5"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 20s

  flight-software:
    <<: *vfa-image
    command: ["vfa-fsw", "run", "--gains", "/opt/vfa/gains/gain-table.json",
              "--link", "udp:simulator:14560", "--rate", "100"]
    environment:
      <<: *zenoh-client
      VFA_MAVLINK_KEY: ${VFA_MAVLINK_KEY:?set VFA_MAVLINK_KEY to 64 hexadecimal digits (MAVLink 2 signing key)}
    restart: on-failure
    depends_on:
      zenoh-router:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "vfa-ground", "status", "--timeout", "3"]
      interval: 10s
      timeout: 8s
      retries: 3
      start_period: 20s

  # one-shot: queue the scenario's command sequence through the ground command path (vfa/fsw/cmd),
  # each command applied by the flight software at its scenario time; then the simulator starts
  commander:
    <<: *vfa-image
    command: ["vfa-ground", "play", "/opt/vfa/scenarios/seed-fig1.toml", "--timeout", "120"]
    environment:
      <<: *zenoh-client
    restart: "no"
    depends_on:
      flight-software:
        condition: service_healthy

  logger:
    <<: *vfa-image
    command: ["vfa-ground", "log", "--out", "/logs"]
    environment:
      <<: *zenoh-client
    volumes:
      - vfa-logs:/logs
    restart: unless-stopped
    stop_signal: SIGTERM
    stop_grace_period: 15s
    depends_on:
      zenoh-router:
        condition: service_healthy
    healthcheck:
      # the logger flushes its MCAP file at least every second while samples arrive
      test: ["CMD-SHELL", "find /logs -name '*.mcap' -mmin -1 | grep -q ."]
      interval: 15s
      timeout: 5s
      retries: 3
      start_period: 10s

volumes:
  vfa-logs: {}
