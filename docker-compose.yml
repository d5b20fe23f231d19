# The VFA SITL service as containers: `docker compose up` runs the seed study
# (scenarios/seed-fig1.toml, or VFA_SCENARIO) at the wall clock's pace through the real processes and links:
#
#   simulator (vfa-sim serve) <-- MAVLink 2, UDP 14560, signed --> flight-software (vfa-fsw run)
#        \                                                            /
#         `----- Zenoh (client mode, user/password) --> zenoh-router <-'
#                                            |   (auth + ACL, namespace sitl/compose)
#                                        logger (vfa-ground log) --> volume vfa-logs (MCAP)
#
# Credentials are Docker secrets, generated once (and again to rotate them) with
#   vfa-sitl secrets ./secrets     (MAVLink key, one Zenoh password per role, router config + users)
# Only the Foxglove live view is published on the host, on 127.0.0.1:8765; the router listens inside the
# compose network only, without its REST API (docs/security.md). Ground commands: `docker compose exec ground vfa-ground step az -1 --json`.
# Logs, after `docker compose stop`: `docker cp $(docker compose ps -a -q logger):/logs ./logs`, then
# `vfa-ground plot logs/<file>.mcap -o fig.png` (docs/compose.md).

x-zenoh-client: &zenoh-client
  VFA_ZENOH_MODE: client
  VFA_ZENOH_CONNECT: tcp/zenoh-router:7447
  VFA_ZENOH_CONNECT_TIMEOUT_MS: "30000"
  VFA_ZENOH_NAMESPACE: sitl/compose

# The numerics' platform (docs/compose.md, "Determinism"): OpenBLAS picks its kernels by CPU detection unless
# OPENBLAS_CORETYPE names them, and the kernels differ in the last bits; a host that sets it (and OpenBLAS's other
# tuning variables) passes it to the processes that compute the flight, so containers fly what the host flies.
# No value: taken from the host's environment, and left unset in the container where the host has none.
x-numerics: &numerics
  OPENBLAS_CORETYPE:
  OPENBLAS_L2_SIZE:
  OPENBLAS_NUM_THREADS:
  OMP_NUM_THREADS:

# simulator, flight software, logger and ground run the same image (Dockerfile); each says so, so
# that any one of them can be built or started alone
x-vfa-image: &vfa-image
  build:
    context: .
    args:
      # VFA_BASE_IMAGE=vfa-base:bookworm (docker/build-base-image.sh) where Docker Hub is out of reach;
      # a proxy's CA for pip goes into docker/extra-ca-certs/ (Dockerfile)
      BASE_IMAGE: ${VFA_BASE_IMAGE:-python:3.11-slim}
  image: ${VFA_IMAGE:-vfa-sitl:local}
  # tini as PID 1 forwards SIGTERM, so `docker compose down` stops each process cleanly
  init: true
  # the image runs as the unprivileged user vfa (uid 10001), with no capability at all
  cap_drop: [ALL]
  security_opt: ["no-new-privileges:true"]

secrets:
  mavlink_key:
    file: ${VFA_SECRETS_DIR:-./secrets}/mavlink.key
  zenoh_router_config:
    file: ${VFA_SECRETS_DIR:-./secrets}/zenoh-router.json5
  zenoh_users:
    file: ${VFA_SECRETS_DIR:-./secrets}/zenoh-users.txt
  zenoh_fsw_password:
    file: ${VFA_SECRETS_DIR:-./secrets}/zenoh-fsw.password
  zenoh_sim_password:
    file: ${VFA_SECRETS_DIR:-./secrets}/zenoh-sim.password
  zenoh_ground_password:
    file: ${VFA_SECRETS_DIR:-./secrets}/zenoh-ground.password
  zenoh_logger_password:
    file: ${VFA_SECRETS_DIR:-./secrets}/zenoh-logger.password

services:
  zenoh-router:
    image: eclipse/zenoh:${VFA_ZENOH_ROUTER_VERSION:-1.10.1}
    # the config (vfa-sitl secrets) listens on tcp/0.0.0.0:7447 of the compose network, with
    # user/password authentication, the ACL, no scouting and no REST API
    command: ["-c", "/run/secrets/zenoh-router.json5"]
    # Zenoh reads a configuration file by its extension (.json5), so the secret is mounted under that name
    secrets:
      - source: zenoh_router_config
        target: zenoh-router.json5
      - zenoh_users
    restart: unless-stopped
    # not root, no capabilities: the router only listens on 7447 (> 1024) and reads its secrets
    user: "10001:10001"
    init: true
    cap_drop: [ALL]
    security_opt: ["no-new-privileges:true"]

  # The clock: lockstep paced at 1x by default (--lockstep --speedup 1, the PX4 SITL convention): the plant
  # advances when the flight software has answered, never faster than the wall clock, so the closed loop
  # is the same however the host schedules the containers. VFA_SIM_CLOCK=realtime paces by the wall clock
  # alone, which without SCHED_FIFO (docker-compose.realtime.yml) is at the mercy of the host's load
  # (docs/compose.md, "Real time": on 2 cores, 2 of 5 such runs did not track).
  simulator:
    <<: *vfa-image
    command: ["vfa-sim", "serve", "--scenario", "${VFA_SCENARIO:-/opt/vfa/scenarios/seed-fig1.toml}",
              "--link", "udp:0.0.0.0:14560", "--${VFA_SIM_CLOCK:-lockstep}", "--speedup", "1"]
    environment:
      <<: [*zenoh-client, *numerics]
      VFA_ZENOH_USER: sim
      VFA_ZENOH_PASSWORD_FILE: /run/secrets/zenoh_sim_password
      VFA_MAVLINK_KEY_FILE: /run/secrets/mavlink_key
    secrets: [mavlink_key, zenoh_sim_password]
    # real time: the process asks for SCHED_FIFO and locked memory, and without them falls back to the
    # default scheduler and says so (vfa.Timing / vfa.Status fallback_reasons). Both need the host's
    # consent, so they are in the opt-in docker-compose.realtime.yml (README "Running it in containers")
    depends_on:
      zenoh-router:
        condition: service_started
      # the seed's A_z steps are queued (timed by simulation time) before the run starts
      commander:
        condition: service_completed_successfully
    healthcheck:
      # reading telemetry needs the ground role (the ground service's health check does); this is a process check
      test: ["CMD-SHELL", "test -d /proc/1"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 20s

  flight-software:
    <<: *vfa-image
    command: ["vfa-fsw", "run", "--gains", "/opt/vfa/gains/gain-table.json",
              "--link", "udp:simulator:14560", "--scenario", "${VFA_SCENARIO:-/opt/vfa/scenarios/seed-fig1.toml}"]
    environment:
      <<: [*zenoh-client, *numerics]
      VFA_ZENOH_USER: fsw
      VFA_ZENOH_PASSWORD_FILE: /run/secrets/zenoh_fsw_password
      VFA_MAVLINK_KEY_FILE: /run/secrets/mavlink_key
    secrets: [mavlink_key, zenoh_fsw_password]
    # real time: the process asks for SCHED_FIFO and locked memory, and without them falls back to the
    # default scheduler and says so (vfa.Timing / vfa.Status fallback_reasons). Both need the host's
    # consent, so they are in the opt-in docker-compose.realtime.yml (README "Running it in containers")
    restart: on-failure
    depends_on:
      zenoh-router:
        condition: service_started
    healthcheck:
      # a status query needs the ground role; the health check is a process check
      test: ["CMD-SHELL", "test -d /proc/1"]
      interval: 10s
      timeout: 8s
      retries: 3
      start_period: 20s

  # one-shot: queue the scenario's command sequence through the ground command path (vfa/fsw/cmd),
  # each command applied by the flight software at its scenario time; then the simulator starts
  commander:
    <<: *vfa-image
    command: ["vfa-ground", "play", "${VFA_SCENARIO:-/opt/vfa/scenarios/seed-fig1.toml}", "--timeout", "120"]
    environment:
      <<: *zenoh-client
      VFA_ZENOH_USER: ground
      VFA_ZENOH_PASSWORD_FILE: /run/secrets/zenoh_ground_password
    secrets: [zenoh_ground_password]
    restart: "no"
    depends_on:
      flight-software:
        condition: service_healthy

  # the ground station: prints the events of both processes (`docker compose logs -f ground`);
  # commands: `docker compose exec ground vfa-ground status` / `vfa-ground step az -1 --json`
  ground:
    <<: *vfa-image
    command: ["vfa-ground", "echo", "vfa/*/event", "--count", "1000000000", "--timeout", "31536000"]
    environment:
      <<: *zenoh-client
      VFA_ZENOH_USER: ground
      VFA_ZENOH_PASSWORD_FILE: /run/secrets/zenoh_ground_password
    secrets: [zenoh_ground_password]
    depends_on:
      zenoh-router:
        condition: service_started
    healthcheck:
      # a status query starts a Python process and opens a Zenoh session: every 30 s, not more, beside a
      # control loop that has no SCHED_FIFO here (docs/compose.md, "Real time")
      test: ["CMD", "vfa-ground", "status", "--timeout", "3"]
      interval: 30s
      timeout: 8s
      retries: 3
      start_period: 20s

  logger:
    <<: *vfa-image
    command: ["vfa-ground", "log", "--out", "/logs"]
    environment:
      <<: *zenoh-client
      VFA_ZENOH_USER: logger
      VFA_ZENOH_PASSWORD_FILE: /run/secrets/zenoh_logger_password
    secrets: [zenoh_logger_password]
    volumes:
      - vfa-logs:/logs
    restart: unless-stopped
    stop_signal: SIGTERM
    stop_grace_period: 15s
    depends_on:
      zenoh-router:
        condition: service_started
    healthcheck:
      # the logger flushes its MCAP file at least every second while samples arrive
      test: ["CMD-SHELL", "find /logs -name '*.mcap' -mmin -1 | grep -q ."]
      interval: 15s
      timeout: 5s
      retries: 3
      start_period: 10s

  # the Foxglove live view (vfa-ground live, project issue 13): Foxglove -> Open connection -> Foxglove
  # WebSocket -> ws://127.0.0.1:8765, layout ground/foxglove/vfa-layout.json. It reads what the logger
  # reads (the logger role). The WebSocket has no authentication of its own, so it is published on the
  # host's loopback only; inside the container it listens on all interfaces of the compose network,
  # which --insecure permits (with a warning) since there is no TLS certificate here.
  live:
    <<: *vfa-image
    command: ["vfa-ground", "live", "--host", "0.0.0.0", "--port", "8765", "--insecure"]
    environment:
      <<: *zenoh-client
      VFA_ZENOH_USER: logger
      VFA_ZENOH_PASSWORD_FILE: /run/secrets/zenoh_logger_password
    secrets: [zenoh_logger_password]
    ports:
      - "127.0.0.1:${VFA_LIVE_PORT:-8765}:8765"
    restart: unless-stopped
    depends_on:
      zenoh-router:
        condition: service_started
    healthcheck:
      test: ["CMD-SHELL", "python3 -c \"import socket; socket.create_connection(('127.0.0.1', 8765), 2)\""]
      interval: 15s
      timeout: 5s
      retries: 3
      start_period: 10s

volumes:
  vfa-logs: {}
