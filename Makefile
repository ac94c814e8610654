# `make run`: set up .venv and run the paper mission in PyBullet; `make test`: set up and run every test;
# `make test-fast`: the tests not marked slow (under a minute; markers in tests/conftest.py).
# `make setup-robot`: the robot's install, the core dependencies only (no simulator, plots or tests).
# Every install takes its versions from constraints.txt, the ones the tests passed with.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
PIP_INSTALL := $(BIN)/pip install --quiet -c constraints.txt

.PHONY: run test test-fast bench setup setup-robot clean

$(STAMP): pyproject.toml constraints.txt
	@$(PY) -m venv --help >/dev/null 2>&1 || { echo "harness: $(PY) has no venv module; run: sudo apt-get install -y python3-venv" >&2; exit 1; }
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(PIP_INSTALL) -e '.[test,cluster]'
	touch $(STAMP)

setup: $(STAMP)

setup-robot:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(PIP_INSTALL) .
	rm -f $(STAMP)

run: $(STAMP)
	$(BIN)/harness run configs/scenarios/paper.yaml --driver pybullet

# the whole suite, the SocketCAN group included: the system packages it needs are
# installed where this can (root), else the one command to run is printed; a skip of
# the group is then a failure
test:
	.ci/system-packages
	$(MAKE) --no-print-directory setup
	HARNESS_CI=1 $(BIN)/python -m pytest -q

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

bench: $(STAMP)
	$(BIN)/harness bench

clean:
	rm -rf $(VENV) results .pytest_cache .hypothesis
