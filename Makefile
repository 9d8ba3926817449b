# Two commands do all set-up on a fresh machine: `make run` and `make test`.
VENV    ?= .venv
PY      := $(VENV)/bin/python
STAMP   := $(VENV)/.installed
export OMP_WAIT_POLICY ?= PASSIVE
export RAY_USAGE_STATS_ENABLED ?= 0

.PHONY: run test lint redteam clean touch-grids touch-policies

$(STAMP): pyproject.toml Makefile
	python3 -m venv $(VENV)
	$(VENV)/bin/pip install -q --upgrade pip
	$(VENV)/bin/pip install -q torch==2.13.0
	$(VENV)/bin/pip install -q -e '.[dev,ray]'  # ray: the Ray backend's test runs on a local 2-node cluster
	touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/taskctl run configs/gear_assembly.yaml --out runs/last

test: $(STAMP)
	$(VENV)/bin/pytest

redteam: $(STAMP)  # every bad input of issue 14 as a real process: handled/total
	$(PY) scripts/redteam.py

# The feeling policies' data and training, one command each (about 7 min a cell, 15-25 min a policy on 2 cores)
TOUCH_GRIDS := $(foreach s,0 1 2 3,data/touch_grid_s$(s).npz)
data/touch_grid_s%.npz: configs/sample_touch.yaml | $(STAMP)
	$(VENV)/bin/taskctl sample --config configs/sample_touch.yaml --seed $* --out $@

touch-grids: $(TOUCH_GRIDS)

touch-policies: $(TOUCH_GRIDS)
	$(VENV)/bin/taskctl train ppo --config configs/train/ppo_touch.yaml
	$(VENV)/bin/taskctl train dqn --config configs/train/dqn_touch.yaml

lint: $(STAMP)
	$(VENV)/bin/ruff check taskctl behaviors hw tests
	$(VENV)/bin/mypy

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache
