# The Zenoh router without the eclipse/zenoh image (project issue 14), for machines that cannot pull it
# from Docker Hub: Zenoh's router mode through eclipse-zenoh, in the project's own image
# (`python3 -m sitl.run.router`, the router `vfa-sitl up` runs), with the same configuration secret, so the
# same user/password authentication, ACL, no scouting and no REST API. Use it on top of the main file:
#
#   docker/build-base-image.sh                      # only where python:3.11-slim cannot be pulled either
#   export VFA_BASE_IMAGE=vfa-base:bookworm         # (the image that script built)
#   docker-compose -f docker-compose.yml -f docker-compose.offline.yml up -d
#
# Here the router has a health check (it accepts TCP connections on 7447), and every Zenoh client
# waits for it. The upstream image has no Python to run that check with, so the main file lets the
# clients wait for the router themselves (VFA_ZENOH_CONNECT_TIMEOUT_MS).

x-router-healthy: &router-healthy
  zenoh-router:
    condition: service_healthy

services:
  zenoh-router:
    image: ${VFA_IMAGE:-vfa-sitl:local}
    build:
      context: .
      args:
        BASE_IMAGE: ${VFA_BASE_IMAGE:-python:3.11-slim}
    command: ["python3", "-m", "sitl.run.router", "/run/secrets/zenoh-router.json5"]
    healthcheck:
      test: ["CMD", "python3", "-c", "import socket; socket.create_connection(('127.0.0.1', 7447), 2).close()"]
      interval: 5s
      timeout: 4s
      retries: 6
      start_period: 5s

  simulator:
    depends_on: *router-healthy
  flight-software:
    depends_on: *router-healthy
  ground:
    depends_on: *router-healthy
  logger:
    depends_on: *router-healthy
  live:
    depends_on: *router-healthy
