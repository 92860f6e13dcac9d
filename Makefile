# ramgen: set-up, generation, tests.  Every target creates the local venv if needed.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
ROBOTS := $(sort $(wildcard robots/*.toml))

.PHONY: all venv generate test clean

all: test

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $@

venv: $(VENV)/.installed

generate: venv
	PYTHONHASHSEED=0 $(PY) -m ramgen.derive --out generated $(ROBOTS)

test: venv
	$(PY) -m pytest -q

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache

.PHONY: simulate compare
simulate: venv
	$(VENV)/bin/ramgen simulate --scheme ram --scenario scenarios/paper.toml --out results

compare: venv
	$(VENV)/bin/ramgen compare --scenario scenarios/paper.toml --out results/compare

.PHONY: bench
$(VENV)/.bench: $(VENV)/.installed
	$(PY) -m pip install -q -e '.[test,bench]'
	touch $@

bench: $(VENV)/.bench
	$(PY) benchmarks/bench.py
	$(PY) benchmarks/robustness.py --draws 200
	$(PY) benchmarks/sweep_bench.py
	$(PY) benchmarks/mujoco_bench.py
