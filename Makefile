# loopdiff developer tasks. Everything runs in .venv; the system pip is never used for project installs.

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip

# torch 2.13.0+cpu (the CPU build, ~190 MB) is not on PyPI: pip takes it from the local wheel
# directory /opt/wheels (torch-2.13.0+cpu-cp311-cp311-manylinux_2_28_x86_64.whl). That directory is
# usually already a find-links of pip's config/env (PIP_FIND_LINKS, ~/.config/pip/pip.conf); it is
# passed explicitly here too so the install does not depend on that config or on /etc/xdg/pip.
# constraints.txt pins torch==2.13.0+cpu, so without that wheel pip fails instead of pulling the
# multi-GB CUDA build from an index.
WHEELS_DIR ?= /opt/wheels
FIND_LINKS := $(if $(wildcard $(WHEELS_DIR)),--find-links $(WHEELS_DIR))
PIP_INSTALL := $(PIP) install $(FIND_LINKS) -c constraints.txt

# A small suite runs faster serially than with pytest-xdist (worker start-up plus torch import
# outweighs the gain on 2 cores). For a big suite: make test PYTEST_ARGS="-q -n auto"
PYTEST_ARGS ?= -q

.PHONY: venv test lint format demo bench docs clean

venv: $(VENV)/.stamp

$(VENV)/.stamp: pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PIP_INSTALL) torch==2.13.0
	$(PIP_INSTALL) -e ".[test,dev,plot,fit]"
	touch $@

test: $(VENV)/.stamp
	$(PY) -m pytest $(PYTEST_ARGS)

lint: $(VENV)/.stamp
	$(PY) -m ruff check . && $(PY) -m ruff format --check . && $(PY) -m mypy

format: $(VENV)/.stamp
	$(PY) -m ruff format .
	$(PY) -m ruff check --fix .

demo: $(VENV)/.stamp
	$(PY) -m fitting.demo --out out/demo

# API docs (docs/_build/html).  Sphinx is installed here, on first use, rather than by `make venv`,
# so that tests and lint do not need it.  -W --keep-going: every warning (a broken docstring,
# a missing reference target in a toctree) fails the build, after all of them are listed; -E
# re-reads every page so that warnings of unchanged pages are not skipped.
docs: $(VENV)/.docs-stamp
	$(PY) -m sphinx -W --keep-going -E -q -b html docs docs/_build/html
	@echo "docs: docs/_build/html/index.html"

$(VENV)/.docs-stamp: $(VENV)/.stamp pyproject.toml constraints.txt
	$(PIP_INSTALL) -e ".[docs]"
	touch $@

bench: $(VENV)/.stamp
	@set -e; for f in benchmarks/*.py; do \
		[ -e "$$f" ] || continue; \
		case "$${f##*/}" in _*) continue;; esac; \
		echo "== $$f"; $(PY) "$$f"; \
	done

clean:
	rm -rf $(VENV) build dist out docs/_build *.egg-info .pytest_cache .mypy_cache .ruff_cache .hypothesis
	find . -path ./.git -prune -o -name __pycache__ -type d -exec rm -rf {} +
