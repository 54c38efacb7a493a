# Set-up contract: `make demo` runs the main job end to end, `make test` runs the suite; both
# create .venv and install what they need on first use.
PYTHON ?= python3
VENV ?= .venv
# A CPU build of torch is installed only when the venv has no torch at all; any build already
# there (CUDA, ROCm) is kept. Elsewhere pick another build, e.g.
#   make TORCH_INDEX=https://download.pytorch.org/whl/cpu        (CPU wheels off PyPI)
#   make TORCH_SPEC="torch==2.13.0" TORCH_INDEX=https://download.pytorch.org/whl/cu126
TORCH_SPEC ?= torch==2.13.0
TORCH_INDEX ?=
DEMO ?= pincer-hidden-obstacle
OUT ?= runs

BIN := $(VENV)/bin
STAMP := $(VENV)/.mascot-installed

.PHONY: setup demo all test bench lint clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -c "import torch" 2>/dev/null || \
		$(BIN)/pip install --quiet $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX)) "$(TORCH_SPEC)"
	$(BIN)/pip install --quiet -e ".[test]"
	touch $@

demo: $(STAMP)
	$(BIN)/mascot-mj run $(DEMO) --out $(OUT)/$(DEMO)

all: $(STAMP)
	$(BIN)/mascot-mj run all --out $(OUT)/all

# One torch thread per test process: the problems in the suite are small, and two processes
# spinning two OpenMP threads each on two cores were measured 10x slower.
test: $(STAMP)
	OMP_NUM_THREADS=$${OMP_NUM_THREADS:-1} $(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_optimiser.py
	$(BIN)/python benchmarks/bench_tracking.py
	$(BIN)/python benchmarks/bench_render.py
	$(BIN)/python benchmarks/bench_separation.py
	$(BIN)/python benchmarks/bench_memory.py
	$(BIN)/python benchmarks/bench_scene.py
	$(BIN)/python benchmarks/bench_sweep.py

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(OUT) .pytest_cache
