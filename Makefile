# Two entry points do all set-up: `make run` and `make test` (each creates .venv on first use).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# torch first and pinned: this CPU build is what the project is tested with, and an unpinned torch
# would pull a multi-GB CUDA build.
TORCH := torch==2.13.0

.PHONY: install run eval results test test-fast lint bench clean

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

# The shipped checkpoint of the full method (seed 0 of its 100,000-step runs, docs/MEASUREMENTS.md),
# evaluated without training.
eval: $(STAMP)
	$(PY) -m distributed.evaluate --config configs/experiments/results.yaml --policy mcts-dqn-online-ego --checkpoint checkpoints/full_method.pt --suite test --episodes 50 --num-actors 2 --out runs/eval-full-method

# docs/RESULTS.md, Part 1 (replay traffic): 33 training runs, the DQN prior's tau tuned for each
# run that learns one (held-out online scenarios), 52 evaluations on 100 scenarios, and the kept
# weights of three Table I rows as paired series. Those three rows' 9 runs train for 100,000 steps
# (24-42 min each here) and their series evaluate the step-0, 10,000, 30,000, 100,000 and last
# weights, each at its own tuned tau; the other 24 runs train for 30,000 steps. Re-running resumes
# what stopped and skips what is done (the reactive run of Part 2, at a third of the steps and
# half the scenarios, took about three hours on 2 cores).
# RESULTS_ARGS=--address auto uses a cluster.
SPECS := configs/experiments/table1.yaml configs/experiments/table2.yaml configs/experiments/table3.yaml
RESULTS_RUNS := runs/results
# Fig. 5's scenario and steps by rule (distributed/plots.py, select_fig5) from the two rows' seed-0 evaluations
FIG5_ARGS := --select-from $(RESULTS_RUNS)/eval/mcts-dqn-offline-s0/report.json $(RESULTS_RUNS)/eval/mcts-dqn-online-ego-s0/report.json
results: $(STAMP)
	$(PY) -m distributed.experiments $(SPECS) --out $(RESULTS_RUNS) $(RESULTS_ARGS)
	$(PY) -m distributed.results $(SPECS) --runs $(RESULTS_RUNS) --out docs/results/replay --beside docs/results/reactive/findings.json
	$(PY) -m distributed.plots fig5 --config configs/experiments/results.yaml --policy mcts-dqn-offline $(RESULTS_RUNS)/train/mcts-dqn-offline-s0/checkpoints/tuned.pt --policy mcts-dqn-online-ego $(RESULTS_RUNS)/train/mcts-dqn-online-ego-s0/checkpoints/tuned.pt $(FIG5_ARGS) --out docs/results/replay/fig5.png

# Two pytest workers: the Ray tests mostly wait on Ray's processes, so one worker runs them (the
# tests/conftest.py grouping) while the other runs the rest; each file's tests stay on one worker.
PYTEST := $(PY) -m pytest -q -n 2 --dist loadgroup --no-loadscope-reorder
test: $(STAMP)
	$(PYTEST)

test-fast: $(STAMP)
	$(PYTEST) -m "not slow"

lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .
	$(PY) -m mypy common actors learner distributed benchmarks tests

bench: $(STAMP)
	$(PY) benchmarks/env_step.py

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache
