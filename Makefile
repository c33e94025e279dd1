# One-command entry points. Each target installs what it needs into .venv first.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.hwp-installed

.PHONY: install test reproduce bench mutation clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# torch first, pinned: 2.13.0 is the CPU build; an unpinned torch pulls a multi-GB CUDA build.
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

# One pytest process per core; --dist loadfile keeps a module (and its module-scoped
# fixtures) on one worker.
test: $(STAMP)
	.ci/install-xvfb
	$(PY) -m pytest -q -n auto --dist loadfile

reproduce: $(STAMP)
	$(VENV)/bin/hwp reproduce --out results

bench: $(STAMP)
	$(VENV)/bin/hwp bench env

# Mutation testing of the core modules (pyproject [tool.mutmut]); about an hour on 2 cores.
mutation: $(STAMP)
	$(PY) -m pip install -q "mutmut>=3.3,<4"
	$(VENV)/bin/mutmut run
	$(VENV)/bin/mutmut results

clean:
	rm -rf $(VENV) results mutants
