# maptr_ros: the commands a user runs. Each sets up .venv first (a no-op when up to date).
VENV ?= $(CURDIR)/.venv
PY := $(VENV)/bin/python
export AMENT_PREFIX_PATH := $(VENV)
export MPLBACKEND := Agg

.PHONY: setup test lint format demo

setup:
	@bash scripts/setup_env.sh

# Replays a synthetic drive through the mapper node; writes out/demo/ (video, PNGs, mAP).
demo: setup
	$(PY) -m maptr_ros.demo --out out/demo

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: setup
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

test: lint
	$(PY) -m pytest test
