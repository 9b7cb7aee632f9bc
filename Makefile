# The two commands of the README.  Both install what they need first (root on
# Debian): system packages, then a virtual environment in $(VENV).
VENV ?= .venv
export CAN_HIL_VENV := $(VENV)
# Everything below runs the environment's own python, can-hil, pytest, ruff.
export VIRTUAL_ENV := $(abspath $(VENV))
export PATH := $(abspath $(VENV))/bin:$(PATH)
PY := $(abspath $(VENV))/bin/python

.PHONY: bump test lint lock

## A full bump scenario through the emulator (ECU processes on a CAN bus).
## Reuses the environment when it exists.  CLOCK=virtual runs it in lock-step
## virtual time (the same numbers on any host); the default is real time, whose
## verdict may be "not in real time" on a slow or busy host (exit status 3).
CLOCK ?= real-time
bump:
	bash .ci/setup
	@can-hil run --scenario bump --controller comfort-sampled --clock $(CLOCK) --out runs/bump \
	  || { rc=$$?; [ $$rc -ne 3 ] || echo "make bump: the run ended but did not keep real" \
	  "time on this host (verdict above: its ride numbers are set aside); 'make bump" \
	  "CLOCK=virtual' gives the numbers of any host" >&2; exit $$rc; }

## The whole test suite, in an environment built from nothing every time:
## lint + declared imports, the CPU-bound tests on two workers, the real-time ones
## (netns emulator, timed stalls: marker serial, tests/conftest.py) alone, then the
## real-vcan tier.
test:
	FRESH_VENV=1 bash .ci/setup
	$(MAKE) --no-print-directory lint
	$(PY) -m pytest -q -n 2 --dist loadfile -m "not vcan and not serial"
	$(PY) -m pytest -q -m "serial and not vcan"
	PYTHON=$(PY) bash .ci/vcan-tier tests/vcan

lint:
	ruff check .
	bash .ci/deps-check
	mypy

## Regenerate requirements/test.lock (what `make test` installs, with hashes) from
## pyproject.toml's ranges and its [test] extra, for CPython 3.11 on any platform.
lock:
	bash .ci/setup
	$(PY) -m pip install -q --disable-pip-version-check uv
	$(PY) -m uv pip compile --quiet pyproject.toml requirements/build.in --extra test \
		--generate-hashes --universal --python-version 3.11 \
		--output-file requirements/test.lock
