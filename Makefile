# The README's commands. `make setup` is idempotent and installs everything on a fresh machine.
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
APT_PACKAGES := libusb-1.0-0 libgl1 libgomp1 proj-data chromium
PYTEST_ARGS ?=

.PHONY: setup apt venv frontend demo test bench lint clean lock

setup: apt venv frontend

apt:
	@missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "apt: installing$$missing"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $$missing; \
	fi

$(VENV)/.installed: requirements.lock pyproject.toml
	@test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements.lock
	$(PY) -m pip install -q --no-deps -e .
	@touch $@

venv: $(VENV)/.installed

frontend:
	@if [ -f frontend/package.json ]; then \
	  if [ ! -d frontend/node_modules ] || [ frontend/package-lock.json -nt frontend/node_modules/.stamp ]; then \
	    (cd frontend && npm ci --no-audit --no-fund && touch node_modules/.stamp); fi; \
	  if [ -f frontend/index.html ]; then (cd frontend && npm run build --silent); fi; \
	fi

demo: setup
	$(VENV)/bin/refpath demo

test: setup
	@if [ -f frontend/package.json ]; then (cd frontend && npm test --silent); fi
	$(VENV)/bin/lint-imports
	$(PY) -m pytest $(PYTEST_ARGS)

# `make bench` lists the benchmarks; `make bench B=metrics` runs one.
bench: setup
	$(PY) -m bench $(B)

# ruff, then the import contracts of pyproject.toml (the floors of docs/architecture.md).
lint:
	$(VENV)/bin/ruff check backend tests bench
	$(VENV)/bin/lint-imports

# Re-pin every dependency from the current venv (run after changing pyproject.toml).
lock:
	$(PY) -m pip freeze --exclude-editable | grep -v '^refpath' > requirements.lock

clean:
	rm -rf $(VENV) frontend/node_modules frontend/dist
