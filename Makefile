# Every target bootstraps .venv itself, so each works on a fresh clone.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

SCENARIO ?= deploy/scenarios/paper-avoidance.toml
# More options of `formation run` for `make demo`, e.g. make demo ARGS="--port 7500"
ARGS     ?=

.PHONY: install demo test bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

# The live fleet: one process per robot, dashboard at http://127.0.0.1:8080, until Ctrl-C.
demo: install
	$(BIN)/formation run $(SCENARIO) $(ARGS)

test: install
	$(BIN)/python -m pytest

bench: install
	$(BIN)/formation bench sim
	$(BIN)/formation bench fleet --followers 10 --rate 100
	$(BIN)/formation bench fleet --followers 50 --rate 50
	$(BIN)/formation bench fleet --floor --followers 10 --rate 100
	$(BIN)/formation bench fleet --floor --followers 50 --rate 50
	$(BIN)/formation bench dashboard

clean:
	rm -rf $(VENV) runs .pytest_cache .hypothesis
