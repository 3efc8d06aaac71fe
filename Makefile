# One command per job; every target that needs the environment depends on it, so a fresh clone needs no other step.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: setup test bench lock clean

setup: $(STAMP)

# The lock is installed as is (hashes checked, nothing resolved), then the package on top without its deps.
$(STAMP): environment.lock pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --require-hashes --no-deps -r environment.lock
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	$(PY) -m ipykernel install --sys-prefix --name python3 --display-name "Python 3 (otta)" >/dev/null
	touch $@

test: $(STAMP)
	$(PY) -m pytest -q

bench: $(STAMP)
	$(VENV)/bin/otta bench novgrid

# Regenerate environment.lock from requirements.in (needs PyPI; pip-tools in a throwaway venv).
lock:
	$(PYTHON) -m venv /tmp/otta-piptools
	/tmp/otta-piptools/bin/pip install --quiet pip-tools
	/tmp/otta-piptools/bin/pip-compile --generate-hashes --allow-unsafe --strip-extras \
		--no-emit-index-url --no-emit-find-links -o environment.lock requirements.in

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
