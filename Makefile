# Two entry points for a fresh machine: `make demo` (the main job) and `make test`.
# Both create or reuse the virtual environment .venv/ (CPython 3.11: the ROS 2 Jazzy wheels).
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.hacoll-installed
PYTEST_ARGS ?=
# `make test` runs the suite in TEST_WORKERS pytest-xdist processes, each on its own
# ROS_DOMAIN_ID (test/conftest.py), a test file per worker (--dist loadfile: a file's
# module-scoped node fixtures start once). One file in one process:
#   make test PYTEST_ARGS='-n 0 test/nodes/test_bringup.py'
# Tests marked `slow` (campaigns, soaks; pytest.ini) run only in `make test-all`.
TEST_WORKERS ?= 3
XDIST := -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder

.PHONY: venv demo test test-all lint bench clean

venv: $(STAMP)

$(STAMP): requirements.txt requirements-test.txt setup.py setup.cfg package.xml
	@$(PYTHON) -c 'import sys; assert sys.version_info[:2] == (3, 11), "need CPython 3.11 for the ROS 2 Jazzy wheels"'
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip setuptools wheel
	$(PY) -m pip install --quiet -r requirements-test.txt
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/hacoll demo

test: $(STAMP)
	$(PY) -m pytest $(XDIST) $(PYTEST_ARGS)

test-all: $(STAMP)
	$(PY) -m pytest $(XDIST) -m '' $(PYTEST_ARGS)

lint: $(STAMP)
	$(PY) -m flake8 hacoll_ros test benchmarks
	$(PY) -m pydocstyle hacoll_ros

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do $(PY) $$b || exit 1; done

clean:
	rm -rf build install log .pytest_cache
