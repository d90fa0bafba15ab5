# `make run`: the main job on the built-in default.  `make test`: the test suite.
# Both create .venv and install the project when missing; the stamp makes a second call quick.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: run test install clean

install: $(STAMP)

$(STAMP): pyproject.toml requirements.lock
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c requirements.lock -e '.[test]'
	touch $(STAMP)

run: $(STAMP)
	$(PY) -m experiments.run $(ARGS)

# Two workers, one test file per group (tests/conftest.py): XLA compiles on one core at a time.
test: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadgroup tests

clean:
	rm -rf $(VENV) runs .cache
