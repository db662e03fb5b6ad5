# Two commands for a newcomer: `make demo` and `make test`. Both create (or reuse) .venv in the repo.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
EXTRAS ?= test
comma := ,
STAMP := $(VENV)/.installed-$(subst $(comma),-,$(EXTRAS))

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# torch first and pinned: a CPU build lies on this machine's disk; a bare `torch` pulls a multi-GB CUDA build.
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[$(EXTRAS)]"
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/dreamgrasp demo --out runs/demo

test: $(STAMP)
	$(VENV)/bin/ruff check dreamgrasp_env agents recon tests benchmarks examples
	OMP_WAIT_POLICY=PASSIVE $(PY) -m pytest -q

bench: $(STAMP)
	$(PY) benchmarks/env_speed.py
	$(PY) benchmarks/collision.py
	$(PY) benchmarks/ik.py
	$(PY) benchmarks/rasterizer.py
	$(PY) benchmarks/recon_time.py

clean:
	rm -rf $(VENV) runs .pytest_cache
