# One image for every role of `formation` (router, tracker, agent, supervisor, run, reference, ...).
#
#   docker build -t formation:local .
#   docker run --rm formation:local --help
#   docker run --rm -p 7447:7447 formation:local router --listen tcp/0.0.0.0:7447
#   docker run --rm formation:local agent --id 1 --connect tcp/ROUTER_HOST:7447
#
# The entrypoint is the `formation` console script; the command is the role and its flags.
# Every flag can also come from its environment variable (FORMATION_LISTEN, FORMATION_CONNECT,
# FORMATION_FLEET, FORMATION_ID, FORMATION_CONFIG, FORMATION_OUT); a flag wins over its variable.
# Results go to the /results volume. See docs/deployment.md and docker-compose.yml.
#
# The base image is a build argument. The default is the official Python image (needs a registry);
# without one, `make base-image` builds formation-base:local from Debian's packages (with a wheelhouse,
# so the `pip install` below needs no network either):
#   docker build --build-arg BASE_IMAGE=formation-base:local -t formation:local .
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLBACKEND=Agg \
    OPENBLAS_NUM_THREADS=1 \
    PATH=/opt/formation/bin:$PATH

# The project (what .dockerignore lets through), installed as a regular package into its own virtual
# environment (the same on either base: Debian's python3 refuses system-wide pip installs).
COPY . /src
RUN python3 -m venv /opt/formation \
 && /opt/formation/bin/pip install /src \
 && mkdir -p /app \
 && cp -r /src/experiments /app/experiments \
 && rm -rf /src

# Non-root user; it owns the results directory, so a fresh named volume mounted there is writable.
RUN useradd --system --uid 10001 --user-group --create-home --home-dir /home/formation formation \
 && mkdir -p /results /keys \
 && chown formation:formation /results /keys
USER formation
WORKDIR /app
VOLUME ["/results"]

# Zenoh router port (only the router needs it published).
EXPOSE 7447/tcp

ENTRYPOINT ["formation"]
CMD ["--help"]
