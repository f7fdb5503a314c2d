# limitrace: `make up` races, `make test` tests. Both set up .venv first if needed.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
TORCH  := torch==2.13.0

.PHONY: setup up test lint format bench clean

# Idempotent: re-runs only when pyproject.toml changes or the venv is missing.
$(STAMP): pyproject.toml
	@test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q $(TORCH)
	$(PY) -m pip install -q -e '.[dev]'
	@touch $(STAMP)

setup: $(STAMP)

up: setup
	$(VENV)/bin/limitrace up

# pytest exits 5 when it collects no test: for this suite that means it is broken.
test: setup
	@$(PY) -m pytest $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "pytest collected no tests: the suite is broken" >&2; exit 1; fi; \
	exit $$rc

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

format: setup
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/ruff format .

bench: setup
	$(PY) benchmarks/bus_latency.py
	$(PY) benchmarks/sim_speed.py
	$(PY) benchmarks/world_model.py --plots docs/img
	$(PY) benchmarks/scenarios.py --plots docs/img
	$(PY) benchmarks/hot_swap.py
	$(PY) benchmarks/fleet.py
	$(PY) benchmarks/fleet.py --browser
	$(PY) benchmarks/dashboard.py
	$(PY) benchmarks/dashboard.py --lidar

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .mypy_cache
