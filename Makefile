# Two commands do all the set-up on a fresh machine (Python 3.11+ with venv):
#   make run    the main job (see README)
#   make test   lint + the whole test suite (what .ci/run calls)
VENV ?= .venv
PYTHON ?= python3
BIN = $(VENV)/bin

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	# the exact simulator's and the onboard core's compiled modules, once, side by side (~35 s
	# each); a failure of either stops the set-up
	$(BIN)/python -m swarm.sim.exact_kernel & exact=$$!; \
	  $(BIN)/python -m swarm.core.kernels && wait $$exact
	touch $@

.PHONY: setup run test bench
setup: $(BIN)/.installed

run: $(BIN)/.installed
	$(BIN)/swarm check configs/paper-field.toml --mode deployed
	$(BIN)/swarm sitl configs/paper-field.toml --duration 60 --out runs/sitl --plots

# the pure tests (math, simulators) on both cores at once; the integration tests with one vehicle
# or link each two at a time (under a core each: 178 s for 344 s of them); those that run a
# swarm or load the CPU themselves (marked alone) one at a time, as two would starve each other
test: $(BIN)/.installed
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -n 2 tests/unit tests/sim tests/test_architecture.py
	$(BIN)/python -m pytest -n 2 -m "not alone" tests/integration
	$(BIN)/python -m pytest -m alone tests/integration

bench: $(BIN)/.installed
	$(BIN)/python benchmarks/bench_exact.py
	$(BIN)/python benchmarks/bench_deployed.py --count 100
	$(BIN)/python benchmarks/bench_mock.py
	$(BIN)/python benchmarks/bench_sitl.py
	$(BIN)/python benchmarks/bench_step.py
