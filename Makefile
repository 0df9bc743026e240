# Two entry points, both working on a fresh machine with only Python 3.11+ and make:
#   make demo  -- set up .venv, run one default episode (SE, 2 escorts), write out/
#   make test  -- set up .venv, run the test suite (slow tests excluded)
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test test-slow bench calibrate clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/escortopt run --out out

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

bench: $(STAMP)
	$(BIN)/escortopt bench

calibrate: $(STAMP)
	$(BIN)/escortopt calibrate

clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis build *.egg-info
