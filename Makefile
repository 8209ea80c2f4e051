# Two commands do all the set-up on a fresh machine: `make run` and `make test`
# (`make test-learning`: the learning checks the default test run leaves out).
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
TORCH := $(shell grep -o 'torch==[0-9.]*' pyproject.toml)

# What the install leaves uncompiled: the packages' own tests and the parts of the dependencies
# that betrans and its tests never import (they compile when first imported, as anywhere), and
# Hypothesis, whose bytecode pytest never reads (it rewrites a plugin's whole package).
NO_COMPILE := /(tests|_tests|benchmarks|testing/_internal)/|site-packages/(networkx|pip|setuptools|hypothesis|pydantic|rich|werkzeug|grpc|jinja2|typer|sympy/(physics|combinatorics|stats)|scipy/(signal|io)|torch/_inductor/(codegen|fx_passes|kernel)|torch/distributed/(checkpoint|elastic|pipelining)|fontTools/(ttLib|varLib))/

# uv resolves and installs the dependencies in seconds; torch comes first, by $(PY)'s own pip
# (into the bare venv: no pip of its own to bootstrap), because pip finds the CPU build where a
# machine keeps wheels on disk (its find-links) and uv does not look there. Nothing is
# byte-compiled on the way: one compileall on every core does it (a file of a newer Python's
# syntax, in torch's tests, stays source, as pip leaves it).
$(BIN)/betrans: pyproject.toml
	$(PY) -m venv --without-pip $(VENV)
	$(PY) -m pip --python $(BIN)/python install -q --no-compile 'uv>=0.9,<1' $(TORCH)
	$(BIN)/uv pip install -q --python $(BIN)/python pip -e '.[dev]'
	$(BIN)/python -m compileall -qq -j 0 -x '$(NO_COMPILE)' $(VENV)/lib || true
	$(BIN)/python -m compileall -q -j 0 src
	touch $(BIN)/betrans

.PHONY: install run test test-learning lint bench
install: $(BIN)/betrans

# the main job: the committed 10-seed results checked, BeTrans, SAC and the Oracle trained here
# (~3.5 min on 2 idle cores; `make run RUN_FLAGS=--quick-grid`: the whole quick grid, ~15-30 min)
run: install
	$(BIN)/betrans main-job --out runs/main $(RUN_FLAGS)

test: install
	$(BIN)/pytest

# the learning checks (tests/learning/), each test to the worker free first: the BeTrans
# module's three seeds are most of their time; Ray (the grid's ray backend, checked there)
# only for them
test-learning: install $(BIN)/ray
	$(BIN)/pytest -m "learning and not slow" --dist load

$(BIN)/ray: $(BIN)/betrans
	$(BIN)/uv pip install -q --python $(BIN)/python 'ray>=2.40'
	touch $(BIN)/ray

lint: install
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

bench: install
	for f in benchmarks/bench_*.py; do $(BIN)/python $$f; done
