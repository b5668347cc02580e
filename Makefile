# The two set-up commands of the README:
#   make demo   - create .venv, install scanloc, run the main job on a sample log
#   make test   - create .venv, install scanloc with its test extras, run the whole suite
PYTHON ?= python3.11
VENV   ?= .venv
BIN    := $(VENV)/bin
DEMO_OUT ?= demo_out

.PHONY: demo test setup setup-test system-deps clean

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

test: setup-test
	$(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV) $(DEMO_OUT) build *.egg-info
