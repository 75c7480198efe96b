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
# Networking: explicit endpoints only. The router listens on tcp/0.0.0.0:7447; every other role
# connects to tcp/router:7447 (the service name resolves on the compose network). The role commands
# switch Zenoh multicast scouting off themselves. The settings are also given as the FORMATION_*
# environment variables the runtime reads (a flag wins over its variable); tests/test_deploy_compose.py
# checks that flags and variables agree and that every command parses with the real CLI.
# FORMATION_FLEET (the key namespace of the tracker and agents) is taken from the shell or an .env file,
# default "scenario1"; it must equal the [experiment] fleet of the config the supervisor runs.
# Only the router's port is published (7447/tcp), so agents on other machines can join the same router.

x-formation: &formation
  image: formation:local
  build: .
  init: true                      # PID 1 forwards SIGTERM, so `down`/abort stop the roles promptly
  restart: "no"
  stop_grace_period: 10s
  depends_on:
    router:
      condition: service_healthy

x-client-env: &client-env          # tracker and agents
  FORMATION_CONNECT: tcp/router:7447
  FORMATION_FLEET: ${FORMATION_FLEET:-scenario1}   # must equal [experiment] fleet of the supervisor's config

services:
  router:
    image: formation:local
    build: .
    init: true
    restart: "no"
    command: ["router", "--listen", "tcp/0.0.0.0:7447"]
    environment:
      FORMATION_LISTEN: tcp/0.0.0.0:7447
    ports:
      - "7447:7447/tcp"
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 7447), 2).close()"]
      interval: 2s
      timeout: 3s
      retries: 15
      start_period: 2s

  tracker:
    <<: *formation
    command: ["tracker", "--connect", "tcp/router:7447"]
    environment:
      <<: *client-env

  agent1:
    <<: *formation
    command: ["agent", "--id", "1", "--connect", "tcp/router:7447"]
    environment:
      <<: *client-env
      FORMATION_ID: "1"

  agent2:
    <<: *formation
    command: ["agent", "--id", "2", "--connect", "tcp/router:7447"]
    environment:
      <<: *client-env
      FORMATION_ID: "2"

  agent3:
    <<: *formation
    command: ["agent", "--id", "3", "--connect", "tcp/router:7447"]
    environment:
      <<: *client-env
      FORMATION_ID: "3"

  agent4:
    <<: *formation
    command: ["agent", "--id", "4", "--connect", "tcp/router:7447"]
    environment:
      <<: *client-env
      FORMATION_ID: "4"

  supervisor:
    <<: *formation
    command: ["supervisor", "--config", "experiments/scenario1.toml",
              "--connect", "tcp/router:7447", "--out", "/results/scenario1"]
    environment:                  # the supervisor's fleet is the one in its config file
      FORMATION_CONNECT: tcp/router:7447
      FORMATION_CONFIG: experiments/scenario1.toml
      FORMATION_OUT: /results/scenario1
    volumes:
      - ./experiments:/app/experiments:ro
      - results:/results

volumes:
  results:
