# Every target bootstraps .venv itself, so each works on a fresh clone.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

SCENARIO ?= deploy/scenarios/paper-avoidance.toml

.PHONY: install demo test bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: install
	$(BIN)/formation sim $(SCENARIO)

test: install
	$(BIN)/python -m pytest

bench: install
	$(BIN)/formation bench sim

clean:
	rm -rf $(VENV) runs .pytest_cache .hypothesis
