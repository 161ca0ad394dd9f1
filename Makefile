# lerobot-uao: `make test` and `make demo` each create .venv/ (if missing), install, then run.
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.lerobot-uao-installed
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: install test test-fast demo lint format bench clean

# pytest processes. Most tests keep one core busy (torch at one thread, MuJoCo's software renderer),
# so on these 2-core machines two xdist workers cut the wall time by up to half (45 CLI, eval and
# export tests: 278 s serially, 136 s on two; the whole suite, measured in one session: 804 s serially,
# 485 s on two, 1.66x). TEST_WORKERS=0 runs serially.
TEST_WORKERS ?= 2
XDIST := -n $(TEST_WORKERS) --dist loadgroup

install: $(STAMP)

$(STAMP): pyproject.toml tools/bootstrap.sh plugins/lerobot_env_aloha_uao/pyproject.toml
	bash tools/bootstrap.sh
	touch $(STAMP)

# The tests marked `alone` (real Pi0: 18 GB peak) run after the others, by themselves.
test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest $(XDIST) -m "not alone"
	$(PY) -m pytest -m alone

# Unit tests only (skips the slow real-model tests).
test-fast: $(STAMP)
	$(PY) -m pytest $(XDIST) -m "not slow"

demo: $(STAMP)
	$(VENV)/bin/lerobot-uao demo

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: $(STAMP)
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/ruff format .

bench: $(STAMP)
	$(PY) benchmarks/env_throughput.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
