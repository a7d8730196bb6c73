# make test   create .venv, install torch (CPU), torch-scatter, sphgnn[test]; run the test suite.
# Each install step leaves a stamp in .venv, so a second `make test` installs nothing.
# GPU users: `make test TORCH=torch` installs PyPI's default (CUDA) build instead of the CPU one.

PYTHON ?= python3
VENV   ?= .venv
TORCH  ?= torch==2.13.0
PYTEST_ARGS ?=

PY  := $(VENV)/bin/python
PIP := $(PY) -m pip

.PHONY: test install benchmark clean

test: $(VENV)/.sphgnn
	$(PY) -m pytest $(PYTEST_ARGS)

install: $(VENV)/.sphgnn

$(VENV)/.created:
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --upgrade pip
	touch $@

$(VENV)/.torch: $(VENV)/.created
	$(PIP) install "$(TORCH)"
	touch $@

# torch-scatter has no wheel for recent torch: it compiles against the installed torch (~7 min once;
# pip caches the wheel).
$(VENV)/.torch-scatter: $(VENV)/.torch
	$(PIP) install --no-build-isolation torch-scatter
	touch $@

$(VENV)/.sphgnn: $(VENV)/.torch-scatter pyproject.toml
	$(PIP) install -e ".[test]"
	touch $@

benchmark: $(VENV)/.sphgnn
	$(PY) scripts/benchmark.py --output docs/benchmarks.md

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
