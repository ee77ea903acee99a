# Skyring on one machine with docker-compose (docs/operations.md, "Deploying with docker-compose").
#
#   cp .env.example .env      # then replace every change-me value
#   skyring bus-credentials var/bus --router-zid 5e7a11e6b0500001 --agent 'agent=*' --target target=target-1
#   sudo chown -R 10001:10001 var/bus   # the image's user reads its 0600 files (docs/operations.md)
#   docker-compose up -d --build
#   docker-compose up -d --scale agent=3
#
# Services: zenoh (the router, official image pinned to the zenoh-python version), db (PostgreSQL),
# server (the ground station, a Zenoh client of the router), agent (agent hosts, Zenoh peers;
# scalable), target (a simulated target track). tests/deploy/test_compose.py checks the wiring.

x-skyring-image: &skyring-image
  image: skyring:${IMAGE_TAG:-0.1.0}
  build:
    context: .
    args:
      ZENOH_VERSION: "1.10.2"

services:
  zenoh:
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./deploy/zenoh/router-auth.json5:/etc/zenoh/router.json5:ro
      # the bus dictionary (user:password lines, 0600): the router refuses anyone not in it
      - ./var/bus:/run/skyring/bus:ro
    ports:
      # agent hosts outside compose join here with credentials of var/bus; loopback only unless
      # ZENOH_PUBLISH says otherwise (passwords cross in clear without TLS: docs/operations.md)
      - "${ZENOH_PUBLISH:-127.0.0.1:7447}:7447"
    init: true
    restart: unless-stopped

  db:
    image: postgres:16-bookworm
    environment:
      POSTGRES_USER: skyring
      POSTGRES_DB: skyring
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env (see .env.example)}
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "skyring", "-d", "skyring"]
      interval: 5s
      timeout: 3s
      retries: 12
    restart: unless-stopped

  server:
    <<: *skyring-image
    # the paths of its bus credentials and of its storage worker's (never the secrets)
    command: ["serve", "--zenoh-credentials", "/run/skyring/bus/station.json",
              "--zenoh-storage-credentials", "/run/skyring/bus/storage.json"]
    volumes:
      - ./var/bus:/run/skyring/bus:ro
    environment:
      SKYRING_HOST: 0.0.0.0
      SKYRING_PORT: "8000"
      SKYRING_DATABASE_URL: postgresql+psycopg://skyring:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env}@db:5432/skyring
      SKYRING_ZENOH_CONNECT: '["tcp/zenoh:7447"]'
      SKYRING_ADMIN_TOKEN: ${SKYRING_ADMIN_TOKEN:?set SKYRING_ADMIN_TOKEN in .env (at least 16 characters)}
    ports:
      # the API; put a TLS reverse proxy in front of it for anything beyond this machine
      - "${HTTP_PUBLISH:-127.0.0.1:8000}:8000"
    depends_on:
      db:
        condition: service_healthy
      zenoh:
        condition: service_started
    healthcheck:
      test:
        - CMD
        - python
        - -c
        - "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=3).status != 200)"
      interval: 10s
      timeout: 5s
      retries: 6
      start_period: 20s
    init: true
    restart: unless-stopped

  agent:
    # Scalable (--scale agent=N): no container name, no host port. Each replica flies AGENT_UAVS
    # vehicles named after its container's hostname (uav-<hostname>-1, ...), unique per replica.
    <<: *skyring-image
    entrypoint: ["/bin/sh", "-c"]
    command:
      - >-
        exec skyring agent --count "$${AGENT_UAVS}" --id-prefix "uav-$$(hostname)"
        --connect tcp/zenoh:7447 --listen tcp/0.0.0.0:7447 --credentials /run/skyring/bus/agent.json
    volumes:
      - ./var/bus:/run/skyring/bus:ro
    environment:
      AGENT_UAVS: ${AGENT_UAVS:-2}
    depends_on:
      zenoh:
        condition: service_started
    init: true
    restart: unless-stopped

  target:
    <<: *skyring-image
    command: ["target", "--id", "target-1", "--position", "0,0", "--velocity", "0,0",
              "--connect", "tcp/zenoh:7447", "--listen", "tcp/0.0.0.0:7447",
              "--credentials", "/run/skyring/bus/target.json"]
    volumes:
      - ./var/bus:/run/skyring/bus:ro
    depends_on:
      zenoh:
        condition: service_started
    init: true
    restart: unless-stopped

volumes:
  pgdata:
