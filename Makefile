# make test   create .venv, install torch (CPU), torch-scatter, sphgnn[test]; lint; run the test suite.
# Each install step leaves a stamp in .venv, so a second `make test` installs nothing.
# GPU users: `make test TORCH=torch` installs PyPI's default (CUDA) build instead of the CPU one.

PYTHON ?= python3
VENV   ?= .venv
TORCH  ?= torch==2.13.0
PYTEST_ARGS ?=

PY  := $(VENV)/bin/python
PIP := $(PY) -m pip

.PHONY: test lint install demo results benchmark clean

DEMO_RUN := runs/demo

test: lint
	$(PY) -m pytest $(PYTEST_ARGS)

# ruff (pyproject.toml): pycodestyle at 100 columns, pyflakes, imports, bugbear, a docstring on every
# public definition; and the formatter's layout.
lint: $(VENV)/.sphgnn
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .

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

# Train on the synthetic default (a few minutes on 2 CPU cores), evaluate against a constant
# baseline, predict on a rendered test-split panorama; everything lands in $(DEMO_RUN). A rerun
# starts the demo again (--overwrite replaces the earlier demo's run and predictions).
demo: $(VENV)/.sphgnn
	$(PY) scripts/train.py --set output.name=demo --overwrite
	$(PY) scripts/evaluate.py --checkpoint $(DEMO_RUN)/best.pt --baseline --panels 4 --point-clouds 2
	$(PY) scripts/render_synthetic.py --out $(DEMO_RUN)/sample --seed 0 --index 470 --height 256
	$(PY) scripts/predict.py $(DEMO_RUN)/sample/synthetic_s0_000470_rgb.png --checkpoint $(DEMO_RUN)/best.pt --overwrite \
		--out $(DEMO_RUN)/predictions
	@echo "demo run folder: $(DEMO_RUN) (best.pt, eval_test/metrics.json and panels, predictions/)"

# The study of configs/results.yaml: docs/results.md and docs/figures/ (many CPU hours on 2 cores; every
# finished run is kept in docs/results/runs/, so it resumes across sessions; `python scripts/results.py
# --report-only` writes the report from what is stored).
# STUDY_PROCESSES training processes share the runs, STUDY_THREADS torch threads each (two
# single-thread processes train the study's small models 1.1-1.3x as fast as one process on both
# threads of 2 cores, docs/benchmarks.md); the report is written once they are all done, so no timing is taken beside
# a training process. Ctrl-C stops them all, each keeping its run's last.pt.
STUDY_PROCESSES ?= 2
STUDY_THREADS   ?= 1

results: $(VENV)/.sphgnn-results
	@pids=""; for i in $$(seq $(STUDY_PROCESSES)); do \
		$(PY) scripts/results.py --train-only --threads $(STUDY_THREADS) & pids="$$pids $$!"; \
	done; status=0; for p in $$pids; do wait $$p || status=$$?; done; exit $$status
	$(PY) scripts/results.py --report-only

$(VENV)/.sphgnn-results: $(VENV)/.sphgnn
	$(PIP) install -e ".[test,results]"
	touch $@

benchmark: $(VENV)/.sphgnn
	$(PY) scripts/benchmark.py --output docs/benchmarks.md

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
