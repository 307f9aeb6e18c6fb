# Two commands on a fresh machine: `make serve` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
export NUMBA_CACHE_DIR ?= $(CURDIR)/.numba-cache

.PHONY: install dev dashboard serve test bench clean
DASHBOARD := api/dashboard
DASHBOARD_SOURCES := $(shell find $(DASHBOARD)/src -type f 2>/dev/null) \
	$(addprefix $(DASHBOARD)/,package.json package-lock.json build.mjs tsconfig.json)

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

# compileall: an editable install has no byte-code, and where PYTHONDONTWRITEBYTECODE is set every command
# would compile our modules from source again (0.1 s of each CLI start, measured).
$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet -e .
	$(BIN)/python -m compileall -q -x node_modules baker api service
	touch $@

$(VENV)/.dev-installed: pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet -e '.[dev]'
	$(BIN)/python -m compileall -q -x node_modules baker api service
	touch $@ $(VENV)/.installed

install: $(VENV)/.installed

dev: $(VENV)/.dev-installed

# The web dashboard (api/dashboard/dist, not committed): built when missing or older than its sources. Without
# npm the API still serves, and / says how to build the page.
$(DASHBOARD)/dist/index.html: $(DASHBOARD_SOURCES)
	@if ! command -v npm >/dev/null 2>&1; then \
	  echo "npm not found: the dashboard is not built (the API still runs; Node 20 and npm build it)" >&2; \
	else \
	  cd $(DASHBOARD) && { [ node_modules/.package-lock.json -nt package-lock.json ] || \
	    npm ci --no-audit --no-fund; } && npm run --silent build; \
	fi

dashboard: $(DASHBOARD)/dist/index.html

serve: install dashboard
	$(BIN)/meshbake serve $(ARGS)

test: dev dashboard
	PATH="$(CURDIR)/$(BIN):$$PATH" $(BIN)/python -m pytest  # tools the dev extra installs (hadolint) live in the venv

bench: install
	$(BIN)/python -m benchmarks

clean:
	rm -rf $(VENV) .numba-cache .pytest_cache $(DASHBOARD)/dist $(DASHBOARD)/node_modules
