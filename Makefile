# Skyring — every target creates .venv and installs what it needs, so a fresh machine
# needs only Python >= 3.11, Node >= 20.19 with npm (the console in web/), and make.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-dev

.PHONY: run sim test bench lint install clean web web-test

# The operator console (web/): `npm ci` when the lock file changes, a build when a source does.
WEB_DEPS := web/node_modules/.installed
WEB_BUILT := web/dist/.built
WEB_SRC := $(wildcard web/src/*.ts web/src/*/*.ts web/src/*.css) web/index.html web/vite.config.ts web/tsconfig.json

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml setup.py protocol/_judge.c
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

$(WEB_DEPS): web/package.json web/package-lock.json
	cd web && npm ci --no-audit --no-fund
	touch $@

$(WEB_BUILT): $(WEB_DEPS) $(WEB_SRC)
	cd web && npm run build
	touch $@

web: $(WEB_BUILT)

web-test: $(WEB_DEPS)
	cd web && npm test

run: $(STAMP) $(WEB_BUILT)
	$(BIN)/skyring demo

sim: $(STAMP)
	$(BIN)/skyring sim --preset paper-4uav-ring --out out/paper-4uav-ring
	$(BIN)/skyring sim --preset paper-4uav-chain --out out/paper-4uav-chain
	$(BIN)/skyring sim --preset paper-2uav-moving --out out/paper-2uav-moving
	$(BIN)/skyring sim --preset single-uav-800 --out out/single-uav-800
	@echo "figures and CSV written under out/"

test: $(STAMP) $(WEB_BUILT)
	$(BIN)/ruff check .
	$(BIN)/mypy sim_core skyring protocol uav_agent server
	cd web && npm test
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python bench/sim.py
	$(BIN)/python bench/startup.py
	$(BIN)/python bench/codec.py
	$(BIN)/python bench/hub.py
	$(BIN)/python bench/inbox.py
	$(BIN)/python bench/agents.py
	$(BIN)/python bench/live.py
	$(BIN)/python bench/pipeline.py --mode server --seconds 15
	$(BIN)/python bench/pipeline.py --mode full --uavs 500 --hosts 2 --seconds 15

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy sim_core skyring protocol uav_agent server

clean:
	rm -rf $(VENV) out build *.egg-info web/dist web/node_modules
