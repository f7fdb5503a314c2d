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
	$(PY) -m pip install -q -e '.[dev,cluster]'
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
	$(VENV)/bin/lint-imports

format: setup
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/ruff format .

bench: setup
	$(VENV)/bin/limitrace bench bus --doc docs/performance.md
	$(VENV)/bin/limitrace bench sim-speed --doc docs/performance.md
	$(VENV)/bin/limitrace bench world-model --doc docs/world_model.md --plots docs/img
	$(VENV)/bin/limitrace bench scenarios --planner world_model no_world_model rule --trials 100 --doc docs/planner.md --plots docs/img
	$(VENV)/bin/limitrace bench circuits --doc docs/circuits.md --plots docs/img
	$(VENV)/bin/limitrace bench hot-swap --doc docs/performance.md
	$(VENV)/bin/limitrace bench fleet --doc docs/performance.md --plots docs/img
	$(VENV)/bin/limitrace bench fleet --browser --doc docs/performance.md --plots docs/img
	$(VENV)/bin/limitrace bench dashboard --doc docs/dashboard.md
	$(VENV)/bin/limitrace bench dashboard --lidar --doc docs/dashboard.md

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .mypy_cache
