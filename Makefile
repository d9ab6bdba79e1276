# Every target creates .venv on first use; the stamp records which pyproject it was built from,
# so a second call is instant and an edited pyproject reinstalls.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
# GPU=1 adds the gpu extra (JAX's CUDA plugin), so that every target below runs on the GPU; ROS=1 adds
# the ros extra (ROS 2 Jazzy's rclpy and messages as wheels), which the ROS nodes and their tests need
comma := ,
EXTRAS := dev,export$(if $(GPU),$(comma)gpu)$(if $(ROS),$(comma)ros)
STAMP := $(VENV)/.installed-$(shell cksum pyproject.toml | cut -d' ' -f1)$(if $(GPU),-gpu)$(if $(ROS),-ros)

ALGO ?= moseac
ARGS ?=
TRAIN_FLAGS := $(if $(HZ),--hz $(HZ)) $(if $(STEPS),--steps $(STEPS)) $(if $(ENVS),--num-envs $(ENVS)) $(if $(SEED),--seed $(SEED))

PSI ?= 1e-5 3e-5 1e-4 3e-4 1e-3
SEEDS ?= 3

.PHONY: help venv test test-slow lint mutants train sweep export bench bench-gpu demo dynamics finetune paper clean

help:
	@echo "make train ALGO=moseac|seac|sac [HZ=20] [STEPS=N] [ENVS=N] [SEED=N] [ARGS='--field value ...'] [GPU=1]"
	@echo "               GPU=1 (any target): install JAX's CUDA plugin into .venv first, so JAX runs on the GPU"
	@echo "               ROS=1 (any target): install ROS 2 Jazzy's rclpy into .venv first, for the ROS nodes and their tests"
	@echo "make test      run the test suite, less the tests marked slow (make test-slow runs those; CI runs both)"
	@echo "make lint      ruff: lint and format check (configured in pyproject.toml)"
	@echo "make sweep PSI=\"1e-5 1e-4\" SEEDS=3   one vmapped program over psi values and seeds"
	@echo "make export RUN=runs/<run> [BEST=1]  policy.onnx (BEST=1: policy_best.onnx) beside the run, verified"
	@echo "make dynamics  the bundled models' recipe (experiments.dynamics.studies bundle) into runs/dynamics-<time>/"
	@echo "               (ARGS='bundle --replace-committed' replaces the bundled envs/limo/assets models)"
	@echo "make dynamics DATA=<csv | bag>  fit a Transformer on your recording into runs/dynamics-<time>/"
	@echo "make finetune DATA=<csv | bag> [MODEL=<file>]  fine-tune MODEL on it into runs/finetune-<time>/"
	@echo "make bench     run the benchmarks (report in a new runs/bench-<time>/; ARGS='--out benchmarks/results' replaces the committed one)"
	@echo "make bench-gpu GPU=1  on a GPU: short benchmarks + MOSEAC at 1,024 envs (<= 3 min), < 5 min in all, in a new"
	@echo "               runs/bench-gpu-<time>/; names the device each part ran on; without a GPU says so"
	@echo "make paper [ARGS=--quick]  the paper's comparison: MOSEAC (with and without alpha_max), SEAC, SAC 10/20/60 Hz x 3 seeds, tables and figures in experiments/paper/results/"
	@echo "make demo [RUN=runs/<run>]  the map-aware planner (or the run's policy) driving to all 8 goals, drawn to runs/demo.png"

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[$(EXTRAS)]'
	rm -f $(VENV)/.installed-*
	touch $@

venv: $(STAMP)

# Two pytest workers (pytest-xdist), each test file on one worker so that its module fixtures are
# built once; TEST_WORKERS=1 runs them in one process. make test leaves out the tests marked slow
# (whole commands run end to end, two devices in a child process: a minute or more each), so that it
# stays within minutes; make test-slow runs just those, and CI runs both.
TEST_WORKERS ?= 2
PYTEST_WORKERS = $(if $(filter-out 1,$(TEST_WORKERS)),-n $(TEST_WORKERS) --dist loadfile)
test: $(STAMP)
	$(PY) -m pytest -q -m "not slow" --durations=20 $(PYTEST_WORKERS)

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow $(PYTEST_WORKERS)

lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .

# Mutation testing of vtsrl/ on a copy of HEAD (not part of test: hours on one core);
# report in benchmarks/results/mutants.md. ARGS='--modules sac scheduler' narrows it.
mutants: $(STAMP)
	$(PY) benchmarks/mutants.py $(ARGS)

train: $(STAMP)
	$(PY) -m train train --algo $(ALGO) $(TRAIN_FLAGS) $(ARGS)

sweep: $(STAMP)
	$(PY) -m train sweep --field psi --values $(PSI) --seeds $(SEEDS) --algo $(ALGO) $(TRAIN_FLAGS) $(ARGS)

export: $(STAMP)
	@test -n "$(RUN)" || (echo "usage: make export RUN=runs/<run> [BEST=1]" >&2; exit 2)
	$(PY) -m train export --run $(RUN) $(if $(BEST),--policy best) $(ARGS)

# DATA=<recording> (a CSV, a ROS 2 bag folder or a ROS 1 .bag): fit a Transformer on it from scratch
NOW := $(shell date +%Y%m%d-%H%M%S)
dynamics: $(STAMP)
	$(if $(DATA),$(PY) -m train dynamics fit --data $(DATA) --out runs/dynamics-$(NOW)/transformer $(ARGS),$(PY) -m experiments.dynamics.studies $(or $(ARGS),bundle))

# Progressive-unfreezing fine-tune of MODEL (default: the bundled Transformer) on DATA, into a new
# runs/finetune-<time>/transformer.msgpack that `make train ARGS="--dynamics <that file>"` uses
MODEL ?= envs/limo/assets/transformer.msgpack
finetune: $(STAMP)
	$(PY) -m train dynamics fine-tune --init $(MODEL) --data $(DATA) --out runs/finetune-$(NOW)/transformer.msgpack $(ARGS)

bench: $(STAMP)
	$(PY) -m benchmarks $(ARGS)

bench-gpu: $(STAMP)
	$(PY) -m benchmarks.gpu $(ARGS)

paper: $(STAMP)
	$(PY) -m experiments.paper.run $(ARGS)

demo: $(STAMP)
	$(PY) -m train demo $(if $(RUN),--run $(RUN)) $(ARGS)

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis
