# Two commands: `make demo` and `make test`. Each creates .venv on first use (or when pyproject.toml changed).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-all lint train clean-venv

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[test,dev]"
	touch $(STAMP)

demo: $(STAMP)
	MUJOCO_GL=egl $(PY) -m eval.demo

test: $(STAMP)
	MUJOCO_GL=egl $(PY) -m pytest -m "not slow" -q

test-all: $(STAMP)
	MUJOCO_GL=egl $(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

train: $(STAMP)
	MUJOCO_GL=egl $(PY) -m train.all

clean-venv:
	rm -rf $(VENV)
