# The two commands of the README:
#   make demo   run the whole graph on the built-in simulator (cafeteria scene), print the chairs
#   make test   the whole test suite, lint (ruff) and a type check of the core
# Both create or reuse .venv from the pinned requirements; nothing is installed by hand.

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.requirements-stamp
# The numba kernels' cache: stale once a file of kernels changes (a pull, an edit).
KERNELS := $(VENV)/.kernels-stamp
DEMO_DURATION ?= 60
DEMO_OUT ?= runs/demo

.PHONY: venv demo test lint typecheck bench clean

$(STAMP): requirements.txt requirements-dev.txt setup.py
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet -r requirements-dev.txt
	$(PY) -m pip install --quiet --no-deps -e .
	touch $(STAMP)

# Compile the numba kernels into their cache (about 45 s) after an install and whenever a
# file of kernels changed: the nodes then load them in a second instead of each compiling
# them at start (which costs the first half minute of a run).
$(KERNELS): $(STAMP) $(wildcard chair_perception/core/*.py)
	$(PY) -c "import chair_perception.tools.frames as f, chair_perception.core.camera as c; \
		f.warmup(2); c.warmup()"
	touch $(KERNELS)

venv: $(KERNELS)

demo: $(KERNELS)
	rm -rf $(DEMO_OUT)
	$(VENV)/bin/chair-perception launch --scene cafeteria --duration $(DEMO_DURATION) \
		--record $(DEMO_OUT)

lint: $(STAMP)
	$(VENV)/bin/ruff check chair_perception test

typecheck: $(STAMP)
	$(VENV)/bin/mypy chair_perception/core

test: $(KERNELS)
	$(VENV)/bin/ruff check chair_perception test
	$(VENV)/bin/mypy chair_perception/core
	$(PY) -m pytest -q test

bench: $(KERNELS)
	$(VENV)/bin/chair-perception bench

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache
