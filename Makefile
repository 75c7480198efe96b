# formation: `make demo` and `make test` do all the set-up on a fresh machine (Python 3.11 + make).
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install test demo clean base-image compose-test

install: $(STAMP)

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null || { echo "need $(PYTHON) on PATH (or make PYTHON=python3)"; exit 1; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	@# what pip does for an installed package, for this editable one: bytecode written once (a shell with
	@# PYTHONDONTWRITEBYTECODE=1 would compile every module on every start), and the P_form kernel
	@# compiled into numba's cache (otherwise the first large run pays it)
	$(BIN)/python -m compileall -q formation agents tracker supervisor bridge tools
	$(BIN)/python -c "from formation import pform_kernel; print(f'P_form kernel compiled in {pform_kernel.warm():.1f} s')"
	touch $(STAMP)

# Small matrices everywhere: one BLAS thread avoids oversubscribing the 2 cores.
export OPENBLAS_NUM_THREADS ?= 1

# The suite includes tests/test_compose_live.py: with a reachable Docker engine it builds the image
# (on formation-base:local, see base-image) and runs the compose stack and its fault tests; without one
# it is skipped with one line.
test: install
	$(BIN)/python -m pytest -q $(PYTEST_ARGS)

# formation-base:local from Debian packages only (debootstrap of this machine's release, apt source from
# this machine's apt configuration, a wheelhouse made here), for an engine without a registry.
# Cached: when the image with the same inputs exists, this does nothing.
base-image: install
	$(BIN)/python tools/base_image.py

# docker-compose.yml run for real (the documented `up --build --abort-on-container-exit
# --exit-code-from supervisor`, unique project name, always `down -v`), then the container fault tests.
# It makes formation-base:local itself (as base-image does) unless FORMATION_BASE_IMAGE names another base;
# without a reachable engine it is skipped with one line.
compose-test: install
	$(BIN)/python -m pytest -q tests/test_compose_live.py $(PYTEST_ARGS)

# The paper's two scenarios on the distributed system (router, tracker, 4 agents, supervisor),
# then the communication trade-off; tables on stdout, figures and records under results/.
demo: install
	$(BIN)/formation sweep --config experiments/scenario1.toml --out results/scenario1
	$(BIN)/formation sweep --config experiments/scenario2.toml --out results/scenario2
	$(BIN)/formation sweep --config experiments/comm-share.toml --out results/comm-share
	$(BIN)/formation sweep --config experiments/comm-delay.toml --out results/comm-delay
	$(BIN)/formation sweep --config experiments/comm-event.toml --out results/comm-event
	$(BIN)/formation sweep --config experiments/comm-event-noise.toml --out results/comm-event-noise
	@echo "figures: results/{scenario1,scenario2,comm-share,comm-delay,comm-event,comm-event-noise}/*.png"

clean:
	rm -rf $(VENV) results .pytest_cache
