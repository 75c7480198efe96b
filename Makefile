# formation: `make demo` and `make test` do all the set-up on a fresh machine (Python 3.11 + make).
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install test demo clean

install: $(STAMP)

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null || { echo "need $(PYTHON) on PATH (or make PYTHON=python3)"; exit 1; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

# Small matrices everywhere: one BLAS thread avoids oversubscribing the 2 cores.
export OPENBLAS_NUM_THREADS ?= 1

test: install
	$(BIN)/python -m pytest -q $(PYTEST_ARGS)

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
