# pcn-explorer: every set-up step lives here, so a fresh machine needs nothing but `make demo` or `make test`.
PYTHON ?= python3.11
VENV   ?= .venv
BIN    := $(VENV)/bin
PORT   ?= 8000
STORE  ?= runs/store.sqlite
# The suite runs on this many processes (pytest-xdist; each has its own session fixtures, server and
# browser). Much of a browser test's time is waiting, so two processes on two cores take about 30%
# less wall time than one (measured: 7 min 50 s against 11 min 15 s). WORKERS=0 runs in one process.
WORKERS ?= 2
STAMP  := $(VENV)/.installed
TEST_STAMP := $(VENV)/.installed-test

.PHONY: setup demo test test-fast lint format protocol bench bench-server report screenshots clean chromium axe

$(BIN)/python:
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "error: $(PYTHON) not found; install Python 3.11" >&2; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[mujoco]'
	@touch $@

## setup: create .venv and install the project (idempotent)
setup: $(STAMP)

## demo: serve the dashboard on 127.0.0.1:$(PORT) with the bundled checkpoints
demo: setup
	$(BIN)/pcn serve --host 127.0.0.1 --port $(PORT) --checkpoints checkpoints --store $(STORE)

$(TEST_STAMP): $(STAMP) pyproject.toml
	$(BIN)/python -m pip install --quiet -e '.[test,sweep,mujoco]'
	@touch $@

## chromium: Debian's Chromium for the browser tests (Playwright's own download does not work here)
chromium:
	@if command -v chromium >/dev/null 2>&1; then exit 0; fi; \
	if [ "$$(id -u)" = 0 ]; then \
		echo "installing Debian's chromium for the browser tests"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium fonts-dejavu-core >/dev/null; \
	else \
		echo "error: the browser tests need Chromium. Run: sudo apt-get install chromium" >&2; exit 1; \
	fi

## axe: axe-core (npm, pinned in tests/e2e/package-lock.json) for the browser tests' accessibility scan
AXE := tests/e2e/node_modules/axe-core/axe.min.js
$(AXE): tests/e2e/package.json tests/e2e/package-lock.json
	@command -v npm >/dev/null 2>&1 || { \
		if [ "$$(id -u)" = 0 ]; then apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq npm >/dev/null; \
		else echo "error: the accessibility scan needs npm. Run: sudo apt-get install npm" >&2; exit 1; fi; }
	npm ci --prefix tests/e2e --no-audit --no-fund --silent
	@touch $@
axe: $(AXE)

## test: install what the tests need (Chromium and axe-core included) and run the whole suite
test: $(TEST_STAMP) chromium $(AXE)
	$(BIN)/python -m pytest -n $(WORKERS) --dist worksteal

## test-fast: the suite without browser and slow tests
test-fast: $(TEST_STAMP)
	$(BIN)/python -m pytest -n $(WORKERS) --dist worksteal -m "not e2e and not slow"

## lint: ruff lint and format check, mypy
lint: $(TEST_STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

format: $(TEST_STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

## protocol: regenerate frontend/protocol.js's message table from server/protocol.py
protocol: $(STAMP)
	$(BIN)/python -m server.protocol --write

## bench: throughput benchmark against morl-baselines' PCN (prints ratios; not a test)
bench: $(TEST_STAMP)
	$(BIN)/python bench/train_throughput.py

## bench-server: websocket latency and streaming overhead against a server it starts itself
bench-server: $(TEST_STAMP)
	$(BIN)/python bench/server_latency.py --spawn

## report: tables and plots of docs/results/data into docs/results/
report: $(TEST_STAMP)
	$(BIN)/python bench/report.py

## screenshots: re-take the dashboard screenshots in docs/screenshots/ (runs the browser tests)
screenshots: $(TEST_STAMP) chromium $(AXE)
	PCN_E2E_SCREENSHOTS=docs/screenshots $(BIN)/python -m pytest -m e2e

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache .mypy_cache
