# Two entry points: `make demo` and `make test`. Each builds .venv from requirements.lock
# (every package pinned by version and hash) when it is missing or older than the lock.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean-venv lock

$(STAMP): requirements.lock pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --require-hashes --no-deps -r requirements.lock
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/marionette run --demo

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy mocap estimate retarget simulate pipeline
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy mocap estimate retarget simulate pipeline

bench: $(STAMP)
	$(BIN)/python bench/io.py

clean-venv:
	rm -rf $(VENV)

# Regenerate the lock (needs uv; not part of a normal set-up).
lock:
	uv pip compile pyproject.toml build-requirements.in --extra test --extra dev --extra batch \
	  --python-version 3.11 --generate-hashes --no-header -o requirements.lock
