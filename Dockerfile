# One image for the simulator, the flight software and the ground logger (docker-compose.yml).
# The gain table is built here, once, so every container flies the same, certified table.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /opt/vfa
COPY pyproject.toml README.md ./
COPY proto ./proto
COPY simulator ./simulator
COPY fsw ./fsw
COPY ground ./ground
COPY sitl ./sitl
COPY scenarios ./scenarios

RUN pip install . \
    && mkdir -p /opt/vfa/gains /logs \
    && vfa-fsw design --out /opt/vfa/gains/gain-table.json \
    && useradd --system --uid 10001 --no-create-home vfa \
    && chown vfa /logs

USER vfa
VOLUME ["/logs"]
CMD ["vfa-ground", "--help"]
