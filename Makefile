# Set-up and entry points. `make demo` and `make test` each create .venv and install on first use,
# always from requirements.lock (exact versions of everything, transitive dependencies included).
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
LOCK   := requirements.lock
# The resolution the lock records: Linux x86_64, CPython 3.11, the project with its test and lock
# extras, plus the build backend for the editable install. /opt/wheels holds the CPU torch wheel.
LOCK_ARGS := pyproject.toml build-requirements.in --extra test --extra lock \
	--python-version 3.11 --python-platform x86_64-unknown-linux-gnu --find-links /opt/wheels

.PHONY: demo test lint lock clean

$(STAMP): $(LOCK) pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	# torch first, at the lock's pin (the CPU wheel on this machine's disk, never a multi-GB CUDA
	# build); its dependencies and everything else then come from the lock too
	$(PY) -m pip install --quiet --no-deps "$$(grep -E '^torch==' $(LOCK))"
	$(PY) -m pip install --quiet -r $(LOCK)
	# the project itself, without letting pip resolve anything beyond the lock
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	$(PY) -m pip check
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/flightsvc demo

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy
	$(VENV)/bin/lint-imports
	$(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy
	$(VENV)/bin/lint-imports

# Re-resolve the lock on purpose (newest versions pyproject's ranges allow today), then reinstall.
# Review the diff of requirements.lock and run `make test` before committing it.
lock: $(STAMP)
	$(VENV)/bin/uv pip compile --upgrade --quiet $(LOCK_ARGS) -o $(LOCK)
	rm -f $(STAMP)
	$(MAKE) $(STAMP)

clean:
	rm -rf $(VENV) demo_out .pytest_cache .mypy_cache .ruff_cache
