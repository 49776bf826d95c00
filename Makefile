# Two entry points do all set-up: `make run` and `make test` (each creates .venv on first use).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# torch first and pinned: this CPU build is what the project is tested with, and an unpinned torch
# would pull a multi-GB CUDA build.
TORCH := torch==2.13.0

.PHONY: install run test test-fast lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q $(TORCH)
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

# The main job on the embedded default: a short online training of the full method with 2 rollout
# actors on a private Ray this starts (token authentication on, no dashboard), starting from the
# shipped offline model; then evaluation of its checkpoint on the test suite, fanned over 2 Ray
# actors. It starts afresh each time: runs/make-run is replaced.
RUN_DIR := runs/make-run
RUN_STEPS := 25000
RUN_CPUS := 2
run: $(STAMP)
	rm -rf $(RUN_DIR)
	$(PY) -m distributed.launch --config configs/default.yaml --set training.online_steps=$(RUN_STEPS) --set training.probe_every_steps=0 --num-actors 2 --num-cpus $(RUN_CPUS) --out $(RUN_DIR)
	$(PY) -m distributed.evaluate --config configs/default.yaml --policy mcts-dqn-online-ego --checkpoint $(RUN_DIR)/checkpoints/last.pt --suite test --episodes 20 --num-actors 2 --out $(RUN_DIR)/eval

test: $(STAMP)
	$(PY) -m pytest -q

test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow"

lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .
	$(PY) -m mypy common actors learner distributed benchmarks

bench: $(STAMP)
	$(PY) benchmarks/env_step.py

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache
