# Everything runs inside a project-local virtual environment that this
# Makefile creates on first use, so a fresh machine needs only python3 and make.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
STAMP   = $(VENV)/.installed-stamp
FAULT  ?= 3:kt=0.9

.PHONY: demo check test lint typecheck bench campaign clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[sim,test]'
	# MAVProxy, the real ground station of the emulator's interoperability test, goes in
	# light: its own dependency list pulls GUI stacks (its test skips without it).
	$(BIN)/python -m pip install --quiet --no-deps mavproxy pyserial defusedxml pynmeagps \
		|| echo "MAVProxy not installed: its test will be skipped"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/rotor-health demo --fault $(FAULT)

# The fast loop (under a minute on 2 cores): lint, types and the unit tests, i.e.
# not the tests marked integration (real sockets, subprocesses, brokers) or slow.
# Bytecode caching stays on even where the environment turns it off: pytest then
# keeps its assertion-rewritten test modules (gitignored __pycache__), which saves
# about 6 s of every run's collection.
check: $(STAMP)
	$(BIN)/ruff check companion rotorlink sitl_sim harness tests benchmarks
	$(BIN)/ruff format --check companion rotorlink sitl_sim harness tests benchmarks
	$(BIN)/mypy companion rotorlink sitl_sim harness tests benchmarks
	env -u PYTHONDONTWRITEBYTECODE $(BIN)/python -m pytest -q -m "not integration and not slow"

# The whole suite: what CI runs (.ci/run). On WORKERS processes (pytest-xdist): most
# of its wall time is flight tests waiting on simulated time, a third of a core each;
# harness/scheduling.py orders the suite longest first and keeps tests that share a
# flight on one worker.
WORKERS ?= 3
test: $(STAMP)
	$(BIN)/ruff check companion rotorlink sitl_sim harness tests benchmarks
	$(BIN)/ruff format --check companion rotorlink sitl_sim harness tests benchmarks
	$(BIN)/mypy companion rotorlink sitl_sim harness tests benchmarks
	$(BIN)/python -m pytest -n $(WORKERS) --dist loadgroup

lint: $(STAMP)
	$(BIN)/ruff check companion rotorlink sitl_sim harness tests benchmarks
	$(BIN)/ruff format --check companion rotorlink sitl_sim harness tests benchmarks

typecheck: $(STAMP)
	$(BIN)/mypy companion rotorlink sitl_sim harness tests benchmarks

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do $(BIN)/python $$b || exit 1; done

campaign: $(STAMP)
	$(BIN)/quad-sitl campaign --scenarios paper --realizations 100 --out campaign-out

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache
