# Two commands on a fresh machine: `make demo` (the main job) and `make test` (the checks).
# Both build the virtual environment in .venv first: the exact versions pinned in
# requirements.lock (runtime + dev extras), then this package itself without dependencies.
# The venv is brought up to date whenever pyproject.toml or requirements.lock changes.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
LOCK := requirements.lock
# `make lock` regenerates $(LOCK) from pyproject.toml with uv, installed from PyPI into a
# scratch venv outside the repo. Existing pins are kept unless pyproject.toml needs others;
# `make lock UPGRADE=--upgrade` moves every pin to the newest allowed version.
UV_VERSION ?= 0.13.15
UV_VENV ?= /tmp/cnr-uv-$(UV_VERSION)
UV := $(UV_VENV)/bin/uv
UPGRADE ?=

.PHONY: venv demo test lint bench lock browser-check

venv: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml $(LOCK)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r $(LOCK)
	$(BIN)/python -m pip install --quiet --no-deps -e .
	@# a dependency added to pyproject.toml but not to the lock fails here: run `make lock`
	$(BIN)/python -m pip check
	touch $@

$(UV):
	$(PYTHON) -m venv $(UV_VENV)
	$(UV_VENV)/bin/python -m pip install --quiet 'uv==$(UV_VERSION)'

lock: $(UV)
	$(UV) pip compile pyproject.toml --extra dev --universal --python-version 3.11 $(UPGRADE) -o $(LOCK)

demo: venv
	$(BIN)/cnr demo

lint: venv
	$(BIN)/ruff check .
	$(BIN)/mypy

test: lint browser-check
	$(BIN)/pytest -q

# The browser tests need Chromium; say so before a 4-minute run rather than fail inside it.
CHROMIUM ?= $(or $(CNR_CHROMIUM),$(shell command -v chromium),/usr/bin/chromium)
browser-check:
	@[ "$(CNR_SKIP_BROWSER)" = 1 ] || [ -x "$(CHROMIUM)" ] || { echo "make test: Chromium not \
	found at $(CHROMIUM). Install Debian's chromium (sudo apt-get install chromium), set \
	CNR_CHROMIUM=/path/to/chromium, or CNR_SKIP_BROWSER=1 to skip the browser tests." >&2; exit 1; }

bench: venv
	$(BIN)/cnr bench fusion
