# Two commands do all set-up on a fresh machine: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

# Python caches compiled modules in __pycache__ (git ignores it) even where the environment
# says not to: every process of a rehearsal and every test process otherwise compiles the
# project anew, about 1 s of CPU per flight app (docs/performance.md).
unexport PYTHONDONTWRITEBYTECODE

.PHONY: demo compare test check lint typecheck unit fast bench results clean

# uv installs the environment (about 12 s here, where pip took 3 min: pip compiles every
# module of torch to bytecode and resolves in Python). uv does not read pip's configuration,
# so it is handed the wheel folders pip is set up with: where the CPU build of torch lies on
# this kind of machine (a bare torch from the index is the multi-GB CUDA build). Expanded
# where it is used, so that only an install asks pip.
FIND_LINKS = $(sort $(PIP_FIND_LINKS) $(shell $(PY) -m pip config get global.find-links 2>/dev/null))

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet uv
	$(BIN)/uv pip install --quiet --python $(BIN)/python $(addprefix --find-links ,$(FIND_LINKS)) \
		torch==2.13.0 -e '.[dev,train]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/flightapp-rehearse deploy/rehearsals/p1.yaml --out results/rehearsal-p1

compare: $(STAMP)
	$(BIN)/flightapp-sim compare deploy/scenarios/s1.yaml --seeds 0-9 --jobs 2 \
		--out results/s1_compare.md --plots results/s1

test: lint typecheck unit

# The edit loop's fast tier: no real process, no real time, on every core (docs/performance.md).
check: lint typecheck fast

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check flightapp/control flightapp/model mock_px4/sensors.py comms estimation
	$(BIN)/lint-imports --no-cache

typecheck: $(STAMP)
	$(BIN)/mypy flightapp mock_px4 comms estimation

# Every test on every core, the swarm flights one at a time on one worker (tests/conftest.py)
# while the others take the rest: a lockstep flight is a chain of processes waiting on each
# other that leaves part of the machine idle, and two flights at once only slow each other
# (docs/performance.md).
unit: $(STAMP)
	$(BIN)/pytest -n auto --dist loadgroup --durations=25

fast: $(STAMP)
	$(BIN)/pytest -m "not slow" -n auto --durations=15

bench: $(STAMP)
	$(BIN)/python bench/bench_sim.py

results: $(STAMP)
	$(BIN)/python -m flightapp.report.results --seeds 0-9 --jobs 2 --out docs/results.md

clean:
	rm -rf $(VENV) results .mypy_cache .ruff_cache .pytest_cache
