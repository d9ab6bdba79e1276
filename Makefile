# Every target creates .venv on first use; the stamp records which pyproject it was built from,
# so a second call is instant and an edited pyproject reinstalls.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-$(shell cksum pyproject.toml | cut -d' ' -f1)

ALGO ?= moseac
ARGS ?=
TRAIN_FLAGS := $(if $(HZ),--hz $(HZ)) $(if $(STEPS),--steps $(STEPS)) $(if $(ENVS),--num-envs $(ENVS)) $(if $(SEED),--seed $(SEED))

.PHONY: help venv test test-fast train bench demo dynamics clean

help:
	@echo "make train ALGO=moseac|seac|sac [HZ=20] [STEPS=N] [ENVS=N] [SEED=N] [ARGS='--field value ...']"
	@echo "make test      run the test suite"
	@echo "make bench     run the benchmarks (report in benchmarks/results/)"
	@echo "make demo      draw a rollout of a scripted policy to runs/demo.png"

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev,export]'
	rm -f $(VENV)/.installed-*
	touch $@

venv: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q

train: $(STAMP)
	$(PY) -m train train --algo $(ALGO) $(TRAIN_FLAGS) $(ARGS)

bench: $(STAMP)
	$(PY) -m benchmarks $(ARGS)

demo: $(STAMP)
	$(PY) -m train demo $(ARGS)

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis
