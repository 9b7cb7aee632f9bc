# The two commands of the README.  Both install what they need first (root on Debian).
PY ?= python3

.PHONY: bump test lint

## A full bump scenario through the emulator (three ECU processes on a CAN bus).
bump:
	bash .ci/setup
	can-hil run --scenario bump --controller paper --out runs/bump

## The whole test suite: unit + netns emulator tests, then the real-vcan tier.
test:
	bash .ci/setup
	ruff check .
	$(PY) -m pytest -q -m "not vcan"
	bash .ci/vcan-tier tests/vcan

lint:
	ruff check . && ruff format --check .
