# l1quad: two entry points on a fresh machine: `make run` (a scored mission) and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# the versions the suite passed with (`make lock` refreshes it; `make test-latest` tries the newest ones)
LOCK := requirements-lock.txt
# the lock's tool, in a venv of its own (never in .venv)
UV := uv==0.13.15
LOCKVENV := .venv-lock
LATEST := .venv-latest

.PHONY: run test test-unit lint bench lock test-latest clean

# -c $(LOCK): every package pip installs is pinned to the lock, pip and the build backend included (the editable
# install builds without isolation, with the lock's setuptools)
$(STAMP): pyproject.toml $(LOCK)
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q -c $(LOCK) pip setuptools wheel
	# setuptools says "Editable installation." on every editable install (information only, as a warning): not shown
	PYTHONWARNINGS="ignore:Editable installation:UserWarning" $(BIN)/pip install -q -c $(LOCK) --no-build-isolation \
		-e '.[test]'
	# MAVProxy's console for the README's MAVProxy line (tests/test_readme.py); without its dependencies, which
	# would bring OpenCV, VTK and wxPython for modules we do not load (pyserial and defusedxml: the test extra)
	$(BIN)/pip install -q -c $(LOCK) --no-deps MAVProxy
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/l1quad run circle --controller all --out out/circle

# numba's cache filled first, once (testing/warm.py: on a fresh clone both workers and the processes of their first
# tests would each compile the same kernels at once); then two workers, a test file each (its module fixtures, e.g.
# one vehicle, stay in one worker): most integration tests wait on a vehicle's clock or a ground station, so two
# files at once take about 6 min against 9 one at a time
test: lint
	$(BIN)/python -m testing.warm
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

# the tests that start no process (no MAVLink or Zenoh over loopback): a minute
test-unit: $(STAMP)
	$(BIN)/python -m pytest -q -m "not integration"

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/python benchmarks/run_all.py

# the newest versions pyproject's floors allow for Python 3.11 (the test extra, pip and the build backend), and
# MAVProxy resolved alone (it is installed without its dependencies)
lock:
	$(PY) -m venv $(LOCKVENV)
	$(LOCKVENV)/bin/pip install -q '$(UV)'
	$(LOCKVENV)/bin/uv pip compile -q --upgrade --python-version 3.11 --custom-compile-command 'make lock' \
		pyproject.toml tools/lock-extra.in --extra test -o $(LOCK)
	printf '%s\n' '# MAVProxy: installed with --no-deps (see the Makefile), so resolved without its dependencies' \
		>> $(LOCK)
	echo 'MAVProxy>=1.8.70' | $(LOCKVENV)/bin/uv pip compile -q --upgrade --no-deps --no-header \
		--python-version 3.11 - >> $(LOCK)

# the suite on the newest versions the floors allow, in a venv of its own: on a failure tools/latest.py names the
# newer package whose lock version makes the failing tests pass again
test-latest:
	rm -rf $(LATEST)
	$(PY) -m venv $(LATEST)
	$(LATEST)/bin/python -m pip install -q --upgrade pip setuptools wheel
	$(LATEST)/bin/pip install -q --upgrade --upgrade-strategy eager -e '.[test]'
	$(LATEST)/bin/pip install -q --upgrade --no-deps MAVProxy
	$(LATEST)/bin/python tools/latest.py --lock $(LOCK)

clean:
	rm -rf $(VENV) $(LOCKVENV) $(LATEST) out build *.egg-info
