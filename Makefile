# Two commands do all set-up on a fresh machine: `make run` and `make test`.
VENV    ?= .venv
PY      := $(VENV)/bin/python
STAMP   := $(VENV)/.installed
export OMP_WAIT_POLICY ?= PASSIVE
export RAY_USAGE_STATS_ENABLED ?= 0

.PHONY: run test lint redteam clean touch-grids touch-policies view-grids

# A Python 3.11 (pyproject.toml's requires-python): python3.11 if there is one, else python3 if it is 3.11
PYTHON  ?= $(shell for p in python3.11 python3; do command -v $$p >/dev/null 2>&1 && $$p -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' && { echo $$p; break; }; done)

$(STAMP): pyproject.toml requirements.lock Makefile
	@test -n "$(PYTHON)" || { echo "make: no Python 3.11 found (python3.11 or python3); install it (e.g. apt-get install python3.11, or pyenv install 3.11) or give PYTHON=/path/to/python3.11" >&2; exit 2; }
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install -q --upgrade pip
	$(VENV)/bin/pip install -q torch==2.13.0
	$(VENV)/bin/pip install -q -c requirements.lock -e '.[dev,train,plot,ray,mujoco,franka]'  # train, plot: training and eval paper's figures; ray: the Ray backend's test runs on a local 2-node cluster; franka: hw/franka against franky-sim
	$(VENV)/bin/pip install -q -c requirements.lock -e examples/taskctl-example-cell  # an out-of-tree backend (entry point taskctl.backends)
	touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/taskctl run configs/gear_assembly.yaml --out runs/last

# The tests on both cores (a test file per worker), then the serial ones alone: those timed against
# a live server (franky-sim) or sending signals to real processes would feel the other worker's load
test: $(STAMP)
	$(VENV)/bin/pytest -n 2 --dist loadfile -m 'not serial'
	$(VENV)/bin/pytest -m serial

redteam: $(STAMP)  # every bad input of issues 14 and 34 as a real process: handled/total
	$(PY) scripts/redteam.py

# The feeling policies' data and training, one command each (about 7 min a cell, 15-25 min a policy on 2 cores)
TOUCH_GRIDS := $(foreach s,0 1 2 3,data/touch_grid_s$(s).npz)
data/touch_grid_s%.npz: configs/sample_touch.yaml | $(STAMP)
	$(VENV)/bin/taskctl sample --config configs/sample_touch.yaml --seed $* --out $@

touch-grids: $(TOUCH_GRIDS)

# Cells whose view differs by more than a calibration residual (the view-robust PPO's records):
# the platform turned by 2.5 / -3.5 / 4 deg (scene seeds 8-10), the camera mount's hand-eye
# residual drawn at 0.35 deg per axis (0.51 / 0.72 deg in all; seeds 12, 18)
VIEW_SEEDS := 8 9 10 12 18
VIEW_SET_8 := backend.scene.platform.yaw_deg=2.5
VIEW_SET_9 := backend.scene.platform.yaw_deg=-3.5
VIEW_SET_10 := backend.scene.platform.yaw_deg=4.0
VIEW_SET_12 := backend.realism.camera_rotation_deg=0.35
VIEW_SET_18 := backend.realism.camera_rotation_deg=0.35
VIEW_GRIDS := $(foreach s,$(VIEW_SEEDS),data/touch_grid_v$(s).npz)
data/touch_grid_v%.npz: configs/sample_touch.yaml | $(STAMP)
	$(VENV)/bin/taskctl sample --config configs/sample_touch.yaml --seed $* --out $@ --set $(VIEW_SET_$*)

view-grids: $(VIEW_GRIDS)

# The same cell recorded in MuJoCo by the same teach-in and sampler (about 25 min a cell on 2 cores):
# the records of the both-engines feeling PPO (configs/train/ppo_touch_engines.yaml)
data/touch_grid_mj%.npz: configs/sample_touch.yaml | $(STAMP)
	MUJOCO_GL=egl $(VENV)/bin/taskctl sample --config configs/sample_touch.yaml --seed $* --out $@ --set backend.type=mujoco

touch-policies: $(TOUCH_GRIDS) $(VIEW_GRIDS)
	$(VENV)/bin/taskctl train ppo --config configs/train/ppo_touch.yaml
	$(VENV)/bin/taskctl train ppo --config configs/train/ppo_touch_history.yaml
	$(VENV)/bin/taskctl train dqn --config configs/train/dqn_touch.yaml

lint: $(STAMP)
	$(VENV)/bin/ruff check taskctl behaviors hw tests
	$(VENV)/bin/mypy

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache
