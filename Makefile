# The README's two commands: `make demo` (the main job) and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test lint install clean gpu-smoke

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	# A CPU build of torch first: a bare `torch` requirement would pull a multi-GB CUDA build.
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0 || echo "torch 2.13.0 (CPU) not on this machine: pip picks a torch build below"
	$(PY) -m pip install -q -e ".[motion,dev]"
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check .

demo: $(STAMP)
	$(VENV)/bin/dpa-motion demo --out demo_output

# A few optimizer steps of the paper model with mixed precision on 1 and 2 processes (benchmarks/gpu_smoke.py; on the
# CPU without CUDA). It uses the Python given, not a fresh venv: `make gpu-smoke PY=python3 SMOKE_ARGS="--steps 10"`.
gpu-smoke:
	$(PY) benchmarks/gpu_smoke.py $(SMOKE_ARGS)

clean:
	rm -rf $(VENV) demo_output
