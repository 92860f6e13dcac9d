# ramgen: set-up, generation, tests.  Every target creates the local venv if needed.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
ROBOTS := $(sort $(wildcard robots/*.toml))

.PHONY: all venv generate test test-fast test-slow clean

all: test

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $@

venv: $(VENV)/.installed

generate: venv
	PYTHONHASHSEED=0 $(PY) -m ramgen.derive --out generated $(ROBOTS)

# make test: the whole suite (but the `slow` marker, as pyproject's addopts say) on TEST_WORKERS
# xdist workers; the tests that share a built fixture run on one worker (tests/conftest.py).
# make test-fast: the `fast` tier for the edit loop (under a minute), on the same workers.
# pytest's exit 5 (no test collected) fails either, saying so.
TEST_WORKERS ?= 2
PYTEST = rc=0; $(PY) -m pytest -q $(1) || rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "$@: pytest collected no test (exit 5)" >&2; fi; exit $$rc

test: venv
	$(call PYTEST,-n $(TEST_WORKERS) --dist loadgroup --no-loadscope-reorder $(PYTEST_ARGS))

test-fast: venv
	$(call PYTEST,-n $(TEST_WORKERS) -m "fast and not slow" $(PYTEST_ARGS))

# make test-slow: the `slow` marker only (minutes each: longer chains, the Panda under qemu)
test-slow: venv
	$(call PYTEST,-n $(TEST_WORKERS) -m slow $(PYTEST_ARGS))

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
	$(PY) benchmarks/robustness.py --n 200
	$(PY) benchmarks/weld_robustness.py --n 100
	$(PY) benchmarks/sweep_bench.py
	$(PY) benchmarks/mujoco_bench.py

# make family: benchmarks/family.py, random URDF arms and planar chains through generate ->
# scenario new -> check-gains -> simulate (hours on two cores); results/family/family.json
.PHONY: family family-test
family: venv
	$(PY) benchmarks/family.py --out results/family

# make family-test: the family run and its acceptance as a test (the `family` marker)
family-test: venv
	$(call PYTEST,-p no:xdist -m family tests/test_family.py $(PYTEST_ARGS))
