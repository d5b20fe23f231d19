# One image for the simulator, the flight software, the ground tools and (offline) the Zenoh router
# (docker-compose.yml, docker-compose.offline.yml). The gain table is built here, once, so every
# container flies the same, certified table.
#
# Build arguments (docker-compose.yml passes them from the environment; README "Running it in containers"):
#   BASE_IMAGE       a Debian-based image with Python >= 3.11 and its venv module. Default python:3.11-slim
#                    (Docker Hub); without Docker Hub, docker/build-base-image.sh builds vfa-base:bookworm
#                    from Debian packages.
#
# The package registry's CA, for hosts behind a TLS-inspecting proxy: put the certificate (PEM, *.crt or
# *.pem) into docker/extra-ca-certs/ (git ignores it there). The pip step trusts it in addition to the
# base image's bundle; the image's trust store is not changed. A CA certificate is public, and it stays
# in a lower layer of the image.
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

# the project lives in a virtual environment, the same on python:3.11-slim and on a Debian base;
# VFA_CACHE_DIR holds the compiled kernels of the plant and the controller, compiled once at build time
# (proto.cache_dirs, sitl.run.warm_kernels)
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VIRTUAL_ENV=/opt/vfa/venv \
    PATH=/opt/vfa/venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    VFA_CACHE_DIR=/opt/vfa/cache \
    MPLCONFIGDIR=/tmp/matplotlib \
    HOME=/tmp

# The sources are installed from /tmp/src, at the versions of constraints.txt (the host's: .ci/run and the
# README use it too), and removed: the processes, and the kernel warm-up below,
# import the installed package only. (A copy in the working directory would shadow it for `python3 -m`,
# and numba keys its cache by the source file: kernels compiled from that copy were a cache miss for
# the console scripts, about 40 s of compiling at every container start.)
WORKDIR /opt/vfa
COPY pyproject.toml README.md constraints.txt /tmp/src/
COPY proto /tmp/src/proto
COPY simulator /tmp/src/simulator
COPY fsw /tmp/src/fsw
COPY ground /tmp/src/ground
COPY sitl /tmp/src/sitl
COPY scenarios ./scenarios
COPY docker/extra-ca-certs /tmp/extra-ca-certs

RUN set -eu; \
    python3 -m venv "$VIRTUAL_ENV"; \
    for cert in /tmp/extra-ca-certs/*.crt /tmp/extra-ca-certs/*.pem; do \
        [ -f "$cert" ] || continue; \
        [ -f /tmp/build-ca.pem ] || cat /etc/ssl/certs/ca-certificates.crt > /tmp/build-ca.pem; \
        cat "$cert" >> /tmp/build-ca.pem; \
        export PIP_CERT=/tmp/build-ca.pem; \
    done; \
    pip install --upgrade pip; \
    pip install -c /tmp/src/constraints.txt /tmp/src; \
    rm -rf /tmp/build-ca.pem /tmp/extra-ca-certs; \
    mkdir -p /opt/vfa/gains /logs "$VFA_CACHE_DIR"; \
    vfa-fsw design --out /opt/vfa/gains/gain-table.json; \
    python3 -m sitl.run.warm_kernels /opt/vfa/gains/gain-table.json /opt/vfa/scenarios/seed-fig1.toml; \
    useradd --system --uid 10001 --no-create-home --home-dir /tmp --shell /usr/sbin/nologin vfa; \
    chown -R vfa /logs "$VFA_CACHE_DIR"; \
    rm -rf /tmp/* /root/.cache

# no VOLUME here: it would give every service an anonymous volume; compose mounts vfa-logs on the logger
USER vfa
CMD ["vfa-ground", "--help"]
