# l1quad: two entry points on a fresh machine: `make run` (a scored mission) and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test test-unit lint bench clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# setuptools says "Editable installation." on every editable install (information only, as a warning): not shown
	PYTHONWARNINGS="ignore:Editable installation:UserWarning" $(BIN)/pip install -q -e '.[test]'
	# MAVProxy's console for the README's MAVProxy line (tests/test_readme.py); without its dependencies, which
	# would bring OpenCV, VTK and wxPython for modules we do not load (pyserial and defusedxml: the test extra)
	$(BIN)/pip install -q --no-deps 'MAVProxy>=1.8.70'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/l1quad run circle --controller all --out out/circle

# two workers, a test file each (its module fixtures, e.g. one vehicle, stay in one worker): most integration tests
# wait on a vehicle's clock or a ground station, so two files at once take about 5 1/2 min against 8 one at a time
test: lint
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

# the tests that start no process (no MAVLink or Zenoh over loopback): a minute
test-unit: $(STAMP)
	$(BIN)/python -m pytest -q -m "not integration"

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/python benchmarks/run_all.py

clean:
	rm -rf $(VENV) out build *.egg-info
