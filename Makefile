# One command per job; every target that needs the environment depends on it, so a fresh clone needs no other step.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

SCALE ?= small
WORKERS ?= 2
TEST_WORKERS ?= 2

.PHONY: setup test bench bench-peers lock clean reproduce site lab

setup: $(STAMP)

# The lock is installed as is (hashes checked, nothing resolved), then the package on top without its deps.
# --no-compile: pip would byte-compile all ~21,000 modules of the lock, serially (4m46s with it, 2m54s without,
# measured side by side on this machine); Python compiles the ~3,400 that a run imports on their first import.
$(STAMP): environment.lock pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --require-hashes --no-deps --no-compile -r environment.lock
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	$(PY) -m ipykernel install --sys-prefix --name python3 --display-name "Python 3 (otta)" >/dev/null
	touch $@

# The site test drives Debian's headless Chromium; installed once, as root (this project's machines are).
CHROMIUM := /usr/bin/chromium
$(CHROMIUM):
	apt-get update -qq && apt-get install -y -qq chromium >/dev/null

# pytest (unit, behaviour, smoke end-to-end, site) and nbval on the committed notebooks (cells marked
# NBVAL_CHECK_OUTPUT are compared with their committed outputs), split over $(TEST_WORKERS) pytest-xdist workers by
# the groups conftest.py gives (TEST_WORKERS=0 runs it in one process). The environment and Chromium need nothing
# of each other (pip downloads from PyPI, apt from Debian), so a fresh machine builds them side by side.
# A kernel's start imports ipykernel, numpy and matplotlib uncompiled on a fresh --no-compile venv beside the other
# worker: nbval's default 60 s startup timeout failed CI once (report_card, 'Kernel didn't respond in 60 seconds').
test:
	$(MAKE) --no-print-directory -j2 $(STAMP) $(CHROMIUM)
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadgroup --no-loadscope-reorder --nbval-lax -p no:cacheprovider \
		--nbval-kernel-startup-timeout 300 tests notebooks

# Regenerate every chapter at $(SCALE) from data/runs/, training only the runs that are missing.
reproduce: $(STAMP)
	$(VENV)/bin/otta reproduce --scale $(SCALE) --executor process --workers $(WORKERS)

# The book: Jupyter Book 1.x over the committed executed notebooks (never re-executed), into site/ (gitignored);
# builds and reads offline (book/ holds its configuration; build/book/ the generated sources).
site: $(STAMP)
	$(VENV)/bin/otta site

# The chapter notebooks in JupyterLab, from this environment, with the kernel they name (python3: the one `make
# setup` installs into .venv, ahead of any of the user's own by JUPYTER_PATH). LAB_ARGS adds options (the test
# passes --no-browser, a port and a token). As root (this project's machines are) Jupyter needs --allow-root.
LAB_ARGS ?=
lab: $(STAMP)
	JUPYTER_PATH=$(CURDIR)/$(VENV)/share/jupyter $(VENV)/bin/jupyter lab --ServerApp.root_dir=notebooks \
		--MappingKernelManager.default_kernel_name=python3 $(if $(filter 0,$(shell id -u)),--allow-root) $(LAB_ARGS)

bench: $(STAMP)
	$(VENV)/bin/otta bench novgrid
	$(VENV)/bin/otta bench observation
	$(VENV)/bin/otta bench runner
	$(VENV)/bin/otta bench worldcloner
	$(VENV)/bin/otta bench exploration
	$(VENV)/bin/otta bench dreamer
	$(VENV)/bin/otta bench dreamer-selectors
	$(VENV)/bin/otta bench cbwm
	$(VENV)/bin/otta bench imports

# DreamerV3 gradient steps/s against sheeprl 0.8.4 (XS, batch 16x64, 2 threads) on its dummy env and dm_control
# cartpole swing-up. sheeprl lives in a throw-away venv (.peers-venv, built on first use: the CPU torch, then
# sheeprl), never in the lock. Defaults: 3 warm-up + 10 timed updates, 2 repeats per side and env, about an hour
# on a busy 2-core machine (the committed table used --warmup 2 --timed 6 --repeats 1: 25 minutes at load ~9).
bench-peers: $(STAMP)
	$(PY) -m otta_lib.bench.dreamer_peers --out data/bench/dreamer_peers.json

# Regenerate environment.lock from requirements.in (needs PyPI; pip-tools in a throwaway venv).
lock:
	$(PYTHON) -m venv /tmp/otta-piptools
	/tmp/otta-piptools/bin/pip install --quiet pip-tools
	/tmp/otta-piptools/bin/pip-compile --generate-hashes --allow-unsafe --strip-extras \
		--no-emit-index-url --no-emit-find-links -o environment.lock requirements.in

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
