# Two commands for a newcomer: `make demo` and `make test`. Both create (or reuse) .venv in the repo.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
EXTRAS ?= test
comma := ,
STAMP := $(VENV)/.installed-$(subst $(comma),-,$(EXTRAS))
# pytest-xdist workers: one per core, at most 4 (each holds torch, PyBullet and the object library: ~1.5 GB).
TEST_JOBS ?= $(shell n=$$(nproc 2>/dev/null || echo 2); [ $$n -gt 4 ] && n=4; echo $$n)

.PHONY: demo test test-numerics warm lint bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# torch first and pinned: a CPU build lies on this machine's disk; a bare `torch` pulls a multi-GB CUDA build.
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[$(EXTRAS)]"
	# First-use caches (C++ rasterizer, coacd decompositions of the object library, the hand's pieces), built
	# here once rather than in the middle of the first episode or test; 160-200 s on 2 cores when cold.
	$(PY) -m agents.warm
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/dreamgrasp demo --out runs/demo

test: $(STAMP)
	$(VENV)/bin/ruff check dreamgrasp_env agents recon tests benchmarks examples
	$(VENV)/bin/ruff format --check dreamgrasp_env agents recon tests benchmarks examples
	OMP_WAIT_POLICY=PASSIVE $(PY) -m pytest -q -n $(TEST_JOBS) --dist worksteal

# The outcome-sensitive tests alone; .ci/run runs them again under a second CPU variant.
test-numerics: $(STAMP)
	OMP_WAIT_POLICY=PASSIVE $(PY) -m pytest -q -n $(TEST_JOBS) --dist worksteal -m numerics

# Rebuild the first-use caches (after clearing ~/.cache/dreamgrasp, or for another $$DREAMGRASP_CACHE).
warm: $(STAMP)
	$(PY) -m agents.warm

bench: $(STAMP)
	$(PY) benchmarks/env_speed.py
	$(PY) benchmarks/collision.py
	$(PY) benchmarks/ik.py
	$(PY) benchmarks/rasterizer.py
	$(PY) benchmarks/recon_time.py

clean:
	rm -rf $(VENV) runs .pytest_cache
