# Set-up contract: `make demo` runs the main job end to end, `make test` runs the suite; both
# create .venv and install what they need on first use, at the versions of requirements/lock.txt.
PYTHON ?= python3
VENV ?= .venv
# A CPU build of torch is installed only when the venv has no torch at all; any build already
# there (CUDA, ROCm) is kept. torch is not in the lock, so the lock never replaces it. Elsewhere
# pick another build, e.g.
#   make TORCH_INDEX=https://download.pytorch.org/whl/cpu        (CPU wheels off PyPI)
#   make TORCH_SPEC="torch==2.13.0" TORCH_INDEX=https://download.pytorch.org/whl/cu126
TORCH_SPEC ?= torch==2.13.0
TORCH_INDEX ?=
DEMO ?= pincer-hidden-obstacle
OUT ?= runs
LOCK := requirements/lock.txt
# The newest releases the ranges of pyproject.toml allow, in a venv of their own.
LATEST_VENV ?= .venv-latest
# pytest-xdist workers, one torch thread each.
WORKERS ?= 2

BIN := $(VENV)/bin
STAMP := $(VENV)/.mascot-installed
PIP_TORCH = $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX)) "$(TORCH_SPEC)"
# One torch thread per test process: the problems in the suite are small, and processes that
# each spin several OpenMP threads on the same cores oversubscribe them.
PYTEST = OMP_NUM_THREADS=$${OMP_NUM_THREADS:-1} $(1)/python -m pytest

.PHONY: setup demo all test test-all test-latest test-mujoco-oldest lock bench lint docs docs-quick clean

setup: $(STAMP)

$(STAMP): pyproject.toml $(LOCK)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -c "import torch" 2>/dev/null || $(BIN)/pip install --quiet $(PIP_TORCH)
	$(BIN)/pip install --quiet -r $(LOCK)
	$(BIN)/pip install --quiet --no-deps -e .
	touch $@

demo: $(STAMP)
	$(BIN)/mascot-mj run $(DEMO) --out $(OUT)/$(DEMO)

all: $(STAMP)
	$(BIN)/mascot-mj run all --out $(OUT)/all

# The fast tier (what CI runs): everything not marked slow.
test: $(STAMP)
	$(call PYTEST,$(BIN)) -m "not slow" -n $(WORKERS)

# Every test, the slow ones (shipped-scenario runs, videos, 1000 agents, real processes
# interrupted) included, on $(WORKERS) pytest-xdist workers.
test-all: $(STAMP)
	$(call PYTEST,$(BIN)) -n $(WORKERS)

# The fast tier against the newest releases the ranges allow, ignoring the lock: an upstream
# release that breaks the package shows here before a user meets it. torch stays TORCH_SPEC.
test-latest:
	rm -rf $(LATEST_VENV)
	$(PYTHON) -m venv $(LATEST_VENV)
	$(LATEST_VENV)/bin/pip install --quiet --upgrade pip
	$(LATEST_VENV)/bin/pip install --quiet $(PIP_TORCH)
	$(LATEST_VENV)/bin/pip freeze | grep -i "^torch==" > $(LATEST_VENV)/torch.txt
	$(LATEST_VENV)/bin/pip install --quiet --upgrade --upgrade-strategy eager \
		--constraint $(LATEST_VENV)/torch.txt -e ".[test,dask,docs]"
	$(LATEST_VENV)/bin/pip list --format freeze > $(LATEST_VENV)/versions.txt
	$(call PYTEST,$(LATEST_VENV)/bin) -m "not slow" -n $(WORKERS) -p no:cacheprovider

# The fast tier on the oldest MuJoCo the range allows (pyproject: mujoco >= 4.0.1), put first on
# PYTHONPATH over the locked release; the lock holds the newest.
MUJOCO_OLDEST ?= 4.0.1
test-mujoco-oldest: $(STAMP)
	rm -rf .mujoco-$(MUJOCO_OLDEST)
	$(BIN)/pip install --quiet --no-deps --target .mujoco-$(MUJOCO_OLDEST) \
		mujoco==$(MUJOCO_OLDEST) mujoco-core==$(MUJOCO_OLDEST) mujoco-studio==$(MUJOCO_OLDEST)
	PYTHONPATH=$(CURDIR)/.mujoco-$(MUJOCO_OLDEST) $(call PYTEST,$(BIN)) -m "not slow" \
		-n $(WORKERS) -p no:cacheprovider

# Re-resolve the lock from pyproject.toml's ranges (after changing a dependency, or to take
# newer releases once `make test-latest` passes), against the torch of TORCH_SPEC.
lock:
	rm -rf $(VENV)-lock
	$(PYTHON) -m venv $(VENV)-lock
	$(VENV)-lock/bin/pip install --quiet "pip-tools==7.6.2"
	echo "$(TORCH_SPEC)" > $(VENV)-lock/torch.txt
	CUSTOM_COMPILE_COMMAND="make lock" $(VENV)-lock/bin/pip-compile --quiet --upgrade \
		--extra test --extra dask --extra docs --strip-extras --no-emit-index-url --no-emit-find-links \
		--unsafe-package torch --constraint $(VENV)-lock/torch.txt \
		$(if $(TORCH_INDEX),--extra-index-url $(TORCH_INDEX)) --output-file $(LOCK) pyproject.toml
	rm -rf $(VENV)-lock

# Every benchmark but bench_startup.py, which compares with another checkout (--baseline DIR).
# Each writes benchmarks/results/NAME.json, from which the docs' benchmarks page is generated.
bench: $(STAMP)
	$(BIN)/python benchmarks/bench_optimiser.py
	OMP_NUM_THREADS=1 $(BIN)/python benchmarks/bench_tracking.py
	OMP_NUM_THREADS=1 $(BIN)/python benchmarks/bench_tracking.py --parts
	OMP_NUM_THREADS=1 $(BIN)/python benchmarks/bench_render.py
	OMP_NUM_THREADS=1 $(BIN)/python benchmarks/bench_separation.py
	OMP_NUM_THREADS=1 $(BIN)/python benchmarks/bench_memory.py
	OMP_NUM_THREADS=1 $(BIN)/python benchmarks/bench_scene.py
	OMP_NUM_THREADS=1 $(BIN)/python benchmarks/bench_sweep.py
	OMP_NUM_THREADS=1 $(BIN)/python benchmarks/bench_mujoco_releases.py
	$(BIN)/python benchmarks/bench_keyframes.py
	$(BIN)/python benchmarks/bench_show.py
	OMP_NUM_THREADS=1 $(BIN)/python benchmarks/bench_scale.py --quick --evaluations 3

# The documentation site into docs/_build/html: generated pages rewritten, the gallery and the
# notebook executed; any warning (a broken link, an unknown reference, a failing example) fails.
docs: $(STAMP)
	OMP_NUM_THREADS=1 MUJOCO_GL=$${MUJOCO_GL:-egl} $(BIN)/python -m sphinx -W --keep-going -n \
		-b html docs docs/_build/html

# The prose only, for editing it: no gallery, no notebook run (still warnings as errors).
docs-quick: $(STAMP)
	MASCOT_DOCS_QUICK=1 $(BIN)/python -m sphinx -W --keep-going -n -b html docs docs/_build/quick

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(OUT) .pytest_cache docs/_build docs/auto_examples docs/jupyter_execute
