# The Skyring image: `skyring` is the entrypoint, so the one image runs every service of
# docker-compose.yml (serve, agent, target, router, db upgrade, ...).
#
#   docker build -t skyring:0.1.0 .
#   docker run --rm skyring:0.1.0 --version
#
# Stages: `console` builds the operator console (web/, npm ci + vite build); `wheels` builds the wheel of this checkout and of every dependency (a full Python
# image, with the compiler for protocol/_judge.c and any dependency without a binary wheel); `install` installs them into
# a virtual environment from those wheels alone; `runtime` is a slim image with that environment,
# no compiler and no wheels, run as an unprivileged user. tests/deploy/test_compose.py checks it.

# The zenoh-python release; docker-compose.yml runs the router image of the same version
ARG ZENOH_VERSION=1.10.2
ARG PYTHON_IMAGE=python:3.11-slim-bookworm

FROM node:20-bookworm-slim AS console
WORKDIR /web
COPY web/package.json web/package-lock.json ./
RUN npm ci --no-audit --no-fund
COPY web ./
RUN npm run build

FROM python:3.11-bookworm AS wheels
ARG ZENOH_VERSION
WORKDIR /src
COPY pyproject.toml setup.py README.md ./
COPY sim_core sim_core
COPY protocol protocol
COPY uav_agent uav_agent
COPY server server
COPY skyring skyring
RUN pip wheel --no-cache-dir --wheel-dir /wheels . "eclipse-zenoh==${ZENOH_VERSION}"

FROM ${PYTHON_IMAGE} AS install
ARG ZENOH_VERSION
COPY --from=wheels /wheels /wheels
RUN python -m venv /opt/skyring \
    && /opt/skyring/bin/pip install --no-cache-dir --no-index --find-links /wheels \
       skyring "eclipse-zenoh==${ZENOH_VERSION}"

FROM ${PYTHON_IMAGE} AS runtime
RUN groupadd --system --gid 10001 skyring \
    && useradd --system --uid 10001 --gid skyring --create-home --home-dir /var/lib/skyring skyring
COPY --from=install /opt/skyring /opt/skyring
COPY --from=console /web/dist /opt/skyring/web
ENV PATH=/opt/skyring/bin:$PATH \
    SKYRING_WEB_DIR=/opt/skyring/web \
    PYTHONUNBUFFERED=1 \
    MPLBACKEND=Agg
USER skyring:skyring
WORKDIR /var/lib/skyring
# the API (SKYRING_PORT) and an embedded router's default port (when not joining one)
EXPOSE 8000 7447
ENTRYPOINT ["skyring"]
CMD ["serve"]
