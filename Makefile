# The Python requirements.lock is for: its pybullet 3.2.7 has wheels for CPython 3.11 alone (on any other version pip
# builds it from source, which fails) and its numpy 2.4.6 none for 3.10. PY: the first 3.11 on PATH, unless given.
PY_VERSION := 3.11
py-version = $(if $(1),$(shell $(1) -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null))
PY ?= $(firstword $(foreach p,python$(PY_VERSION) python3 python,$(if $(filter $(PY_VERSION),$(call py-version,$(p))),$(p))))
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
CELL ?= ur5_trio
SCENARIO ?= D

RUN_ARGS ?=

.PHONY: setup web-setup foxglove-client-setup deploy-setup lint test test-fast lock bench reproduce reproduce-mobile run credentials clean

WEB := services/input_bridge/web
WEB_STAMP := $(WEB)/node_modules/.installed
CHROMIUM ?= /usr/bin/chromium

setup: $(STAMP)

# $(call apt-install,TARGET,PACKAGE,WHAT NEEDS IT): Debian's PACKAGE, as root or through sudo -n, the package lists
# refreshed only if the first try fails; it says so, and what for, before it starts. Without root or sudo it says
# what will skip and succeeds.
apt-install = if [ "$$(id -u)" = 0 ]; then SUDO=; elif sudo -n true 2>/dev/null; then SUDO="sudo -n"; else \
	  echo "$(1): $(3) need Debian's $(2), which is not installed, and there is no root or sudo to apt-get it:" \
	    "they will skip"; exit 0; fi; \
	echo "$(1): $(3) need Debian's $(2), which is not installed: apt-get install $(2) (once, a minute or two)"; \
	$$SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends $(2) >/dev/null \
	|| { $$SUDO apt-get update -q >/dev/null && \
	     $$SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends $(2) >/dev/null; }

# The browser tests drive Debian's chromium through playwright-core (never a downloaded browser). Without root or
# sudo the chromium step is skipped and says so; those tests then skip, except under CI (TELEOP_REQUIRE_BROWSER=1).
web-setup: $(WEB_STAMP)
	@test -x $(CHROMIUM) || { $(call apt-install,web-setup,chromium,the browser tests (tests/test_webxr_browser.py)); }

# No Docker engine is needed to test docker-compose.yml: `docker-compose config` validates it, and Debian's
# docker-compose is that command. Skipped like chromium (the deployment tests then skip, except under CI).
deploy-setup:
	@command -v docker-compose >/dev/null || docker compose version >/dev/null 2>&1 || \
	  { $(call apt-install,deploy-setup,docker-compose,the docker-compose.yml tests (tests/test_deployment.py)); }

# The Foxglove log checks (tests/test_foxglove.py) read logs with another implementation: @mcap/core, ajv over
# @foxglove/schemas' JSON Schemas, three.js' GLTFLoader. Without npm they skip, except under CI.
FOX_CLIENT := tests/foxglove_client
FOX_STAMP := $(FOX_CLIENT)/node_modules/.installed
foxglove-client-setup: $(FOX_STAMP)

$(FOX_STAMP): $(FOX_CLIENT)/package.json $(FOX_CLIENT)/package-lock.json
	@command -v npm >/dev/null || { echo "foxglove-client-setup: npm is not installed; the Foxglove log checks will skip"; exit 0; }
	cd $(FOX_CLIENT) && npm ci --no-audit --no-fund
	touch $@

$(WEB_STAMP): $(WEB)/package.json $(WEB)/package-lock.json
	@command -v npm >/dev/null || { echo "web-setup: npm is not installed; the page's browser tests will skip"; exit 0; }
	cd $(WEB) && npm ci --no-audit --no-fund
	touch $@

# Every file pip installs is checked against the lock's hashes; the project itself is built with the lock's
# setuptools (no build isolation: nothing unpinned is fetched).
$(STAMP): requirements.lock pyproject.toml
	@if [ -x $(BIN)/python ]; then \
	  [ "$(call py-version,$(BIN)/python)" = $(PY_VERSION) ] || { echo "setup: $(VENV) runs Python" \
	    "$(call py-version,$(BIN)/python), not $(PY_VERSION): rm -rf $(VENV), then make again" >&2; exit 1; }; \
	elif [ -z "$(PY)" ] || [ "$(call py-version,$(PY))" != $(PY_VERSION) ]; then \
	  echo "setup: needs CPython $(PY_VERSION) (requirements.lock's pybullet 3.2.7 has wheels for 3.11 only)," \
	    "and $(or $(PY),python3) is $(or $(call py-version,$(or $(PY),python3)),not there): install" \
	    "python$(PY_VERSION) or run make PY=/path/to/python$(PY_VERSION)" >&2; exit 1; \
	else echo "setup: a venv in $(VENV) with $(PY) ($(PY_VERSION))"; $(PY) -m venv $(VENV); fi
	@echo "setup: installing requirements.lock into $(VENV), each file checked against its hash (about 2.4 GB)"
	$(BIN)/pip install --require-hashes -r requirements.lock
	$(BIN)/pip install --no-deps --no-build-isolation -e .
	touch $(STAMP)

# requirements.lock again from pyproject.toml, with hashes, every version it pins kept (scripts/lock.sh says how)
lock:
	PY="$(PY)" scripts/lock.sh

# ruff (lint and format, config in pyproject.toml) over the tree; mypy over the package code ([tool.mypy])
lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

test: setup web-setup foxglove-client-setup deploy-setup
	$(BIN)/python -m pytest

# The quick loop: every test but the long end-to-end ones (@pytest.mark.slow); no apt-get, no npm
test-fast: setup
	$(BIN)/python -m pytest -m "not slow"

bench: setup
	$(BIN)/python -m bench.run --out out/bench/bench.json

run: setup
	$(BIN)/python -m services.launch --cell $(CELL) --scenario $(SCENARIO) $(RUN_ARGS)

# The bus credentials `make run` makes on its first start, made ahead (for docker compose); ROUTER_NAME: the names
# or addresses other hosts reach the router by, put into its certificate (docs/deployment.md).
ROUTER_NAME ?=
credentials: setup
	$(BIN)/python -m services.runtime.credentials --dir out/bus-credentials $(foreach n,$(ROUTER_NAME),--router-name $(n))

reproduce: setup
	$(BIN)/python -m analysis.reproduce --out out/reproduce $(REPRODUCE_ARGS)

# The mobile cells against ur5_trio on the long payload paths (docs/mobile_bases.md), a report of their own
reproduce-mobile: setup
	$(BIN)/python -m analysis.mobile --out out/mobile

clean:
	rm -rf out $(VENV)
