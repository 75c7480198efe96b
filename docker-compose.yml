# formation on one Docker host: a Zenoh router, the tracker, four robot agents and a supervisor,
# each its own container from the one image built by ./Dockerfile (ENTRYPOINT `formation`).
#
#   docker compose up --build --abort-on-container-exit --exit-code-from supervisor
#   docker compose down            # removes the containers; the results volume stays
#
# The supervisor serves the run configuration (experiments/scenario1.toml, mounted read-only, so
# edits need no rebuild), waits until the tracker and all four agents are alive, runs scenario 1,
# writes /results/scenario1/sweep.json, sweep.csv, the figures and runs/<name>/summary.json of each of its
# 24 runs into the named volume `results`, and exits 0.
# `--abort-on-container-exit` then stops everything else, so `up` ends when the supervisor is done;
# `--exit-code-from supervisor` (which implies it) makes `up` exit with the supervisor's status.
# Read the results with e.g.
#   docker run --rm -v formation_results:/results --entrypoint cat formation:local /results/scenario1/sweep.json
# (the volume is named <project>_results; the project is the directory name unless -p is given).
#
# Secure by default: the one-shot `keys` service runs `formation keys --out /keys --robots 4` into the
# volume `keys` (it keeps keys that are already there), and every role waits for it, mounts it read-only
# and speaks mutual TLS only (FORMATION_KEYS=/keys): the router enforces the access-control policy of
# the folder, so a container on this network without a certificate cannot connect at all. The v1
# `docker-compose` tool also aborts `up --abort-on-container-exit` when `keys` exits; with it, name the
# services: `docker-compose up --build --abort-on-container-exit --exit-code-from supervisor router
# tracker agent1 agent2 agent3 agent4 supervisor` (keys still runs first). `down -v` removes the keys.
#
# Networking: explicit endpoints only. The router listens on tls/0.0.0.0:7447; every other role
# connects to tls/router:7447 (the service name resolves on the compose network). The role commands
# switch Zenoh multicast scouting off themselves. The settings are also given as the FORMATION_*
# environment variables the runtime reads (a flag wins over its variable); tests/test_deploy_compose.py
# checks that flags and variables agree and that every command parses with the real CLI.
# FORMATION_FLEET (the key namespace of the tracker and agents) is taken from the shell or an .env file,
# default "scenario1"; it must equal the [experiment] fleet of the config the supervisor runs.
# Only the router's port is published (7447/tcp), so agents on other machines can join the same router.
#
# Base image: FORMATION_BASE_IMAGE (shell or .env), default the official python:3.11-slim (needs a
# registry). Without one: `make base-image`, then
#   FORMATION_BASE_IMAGE=formation-base:local docker compose up --build --abort-on-container-exit --exit-code-from supervisor
# (here the Compose tool is the `docker-compose` command: same flags). FORMATION_IMAGE names the built
# image (default formation:local). `make compose-test` runs exactly this under a unique project name.
#
# Health: every service's healthcheck asks Zenoh, not a port (python -m formation.health ROLE, over
# mutual TLS as the supervisor identity, the one allowed to query): the router completes a Zenoh
# handshake as a router; the tracker's and each agent's liveliness token
# answers through the router; the supervisor's config queryable replies. Memory limits sit above the
# peak memory measured by `make compose-test` (see docs/deployment.md). The long-lived roles restart
# on failure (a crashed agent comes back and declares itself alive again).


x-build: &build
  context: .
  args:
    BASE_IMAGE: ${FORMATION_BASE_IMAGE:-python:3.11-slim}

x-formation: &formation
  image: ${FORMATION_IMAGE:-formation:local}
  build: *build
  init: true                      # PID 1 forwards SIGTERM, so `down`/abort stop the roles promptly
  restart: on-failure
  stop_grace_period: 10s
  mem_limit: 128m
  volumes:
    - keys:/keys:ro
  depends_on:
    keys:
      condition: service_completed_successfully
    router:
      condition: service_healthy

x-client-env: &client-env          # tracker and agents
  FORMATION_CONNECT: tls/router:7447
  FORMATION_KEYS: /keys
  FORMATION_FLEET: ${FORMATION_FLEET:-scenario1}   # must equal [experiment] fleet of the supervisor's config

x-health: &health                  # the role's liveliness token answers through the router
  interval: 10s
  timeout: 8s
  retries: 3
  start_period: 5s

services:
  keys:                           # one-shot: makes (or keeps) the CA and one key pair per identity
    image: ${FORMATION_IMAGE:-formation:local}
    build: *build
    restart: "no"
    mem_limit: 128m
    command: ["keys", "--out", "/keys", "--robots", "4"]
    volumes:
      - keys:/keys

  router:
    image: ${FORMATION_IMAGE:-formation:local}
    build: *build
    init: true
    restart: on-failure
    mem_limit: 128m
    command: ["router", "--listen", "tls/0.0.0.0:7447"]
    environment:
      FORMATION_LISTEN: tls/0.0.0.0:7447
      FORMATION_KEYS: /keys
    volumes:
      - keys:/keys:ro
    depends_on:
      keys:
        condition: service_completed_successfully
    ports:
      - "${FORMATION_ROUTER_PUBLISH:-7447}:7447/tcp"   # host side: FORMATION_ROUTER_PUBLISH, e.g. 127.0.0.1:17447
    healthcheck:
      test: ["CMD", "python", "-m", "formation.health", "router"]
      interval: 2s
      timeout: 5s
      retries: 15
      start_period: 2s

  tracker:
    <<: *formation
    command: ["tracker", "--connect", "tls/router:7447"]
    environment:
      <<: *client-env
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "formation.health", "tracker"]

  agent1:
    <<: *formation
    command: ["agent", "--id", "1", "--connect", "tls/router:7447"]
    environment:
      <<: *client-env
      FORMATION_ID: "1"
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "formation.health", "agent"]

  agent2:
    <<: *formation
    command: ["agent", "--id", "2", "--connect", "tls/router:7447"]
    environment:
      <<: *client-env
      FORMATION_ID: "2"
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "formation.health", "agent"]

  agent3:
    <<: *formation
    command: ["agent", "--id", "3", "--connect", "tls/router:7447"]
    environment:
      <<: *client-env
      FORMATION_ID: "3"
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "formation.health", "agent"]

  agent4:
    <<: *formation
    command: ["agent", "--id", "4", "--connect", "tls/router:7447"]
    environment:
      <<: *client-env
      FORMATION_ID: "4"
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "formation.health", "agent"]

  supervisor:
    <<: *formation
    restart: "no"                 # it exits when the experiment is done (1 if a run failed)
    mem_limit: 384m               # it keeps the record and draws the figures
    command: ["supervisor", "--config", "experiments/scenario1.toml",
              "--connect", "tls/router:7447", "--out", "/results/scenario1"]
    environment:                  # the supervisor's fleet is the one in its config file
      FORMATION_CONNECT: tls/router:7447
      FORMATION_KEYS: /keys
      FORMATION_CONFIG: experiments/scenario1.toml
      FORMATION_OUT: /results/scenario1
    healthcheck:                  # its config queryable replies through the router
      <<: *health
      test: ["CMD", "python", "-m", "formation.health", "supervisor"]
    volumes:
      - keys:/keys:ro
      - ./experiments:/app/experiments:ro
      - results:/results

volumes:
  results:
  keys:
