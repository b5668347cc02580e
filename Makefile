# The two set-up commands of the README:
#   make demo   - create .venv, install scanloc, run the main job on a sample log
#   make test   - create .venv, install scanloc with its test extras, lint, run the whole suite
PYTHON ?= python3.11
VENV   ?= .venv
BIN    := $(VENV)/bin
DEMO_OUT ?= demo_out

FUZZ_MINUTES ?= 10

.PHONY: demo test lint fuzz setup setup-test system-deps clean

system-deps:
	@bash .ci/system-deps

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

setup: system-deps $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .

setup-test: system-deps $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test]'

demo: setup
	bash scripts/demo.sh $(BIN) $(DEMO_OUT)

lint: setup-test
	$(BIN)/ruff check .

test: lint
	$(BIN)/python -m pytest -q

# the hostile-input campaign's long profile; failing cases are kept in tests/fuzz/regressions/
fuzz: setup-test
	$(BIN)/python scripts/fuzz.py --minutes $(FUZZ_MINUTES)

clean:
	rm -rf $(VENV) $(DEMO_OUT) build *.egg-info
