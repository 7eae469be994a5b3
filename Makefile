# Every target creates the virtual environment if it is missing, installs the project, then runs.
# VENV can point outside the clone (CI reuses one): `make test VENV=/path/to/venv`.
VENV ?= .venv
PYTHON_BOOTSTRAP ?= python3.11
PY := $(VENV)/bin/python
STAMP := $(VENV)/.csar_torchrl-installed

# A shared VENV may hold an editable install of another clone: reinstall for this one.
ifneq ($(shell cat $(STAMP) 2>/dev/null),$(CURDIR))
.PHONY: $(STAMP)
endif

.PHONY: venv install test demo lint docs bench clean

venv: $(STAMP)

# torch/torchvision are pinned explicitly first: an unpinned torch may pull another build.
$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON_BOOTSTRAP) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.14.1 torchvision==0.29.1
	$(PY) -m pip install --quiet -e ".[dev]"
	@echo "$(CURDIR)" > $(STAMP)

install: $(STAMP)

# TEST_JOBS pytest-xdist workers (TEST_JOBS=0: serial, in this process). loadgroup keeps the tests
# marked xdist_group("distributed") (several ranks each, on 127.0.0.1) on one worker, one at a time.
TEST_JOBS ?= 2

test: $(STAMP)
	$(PY) -m pytest -q -n $(TEST_JOBS) --dist loadgroup tests --doctest-modules csar_torchrl

demo: $(STAMP)
	$(PY) recipes/csar.py

lint: $(STAMP)
	$(PY) -m ruff check csar_torchrl tests recipes benchmarks

# The API reference is built from the docstrings; any Sphinx warning fails the build.
docs: $(STAMP)
	$(PY) -m pip install --quiet -e ".[docs]"
	rm -rf docs/_autosummary  # generated: stubs of moved or renamed modules would fail -W
	$(PY) -m sphinx -W --keep-going -b html docs docs/_build/html
	@echo "docs: docs/_build/html/index.html"

bench: $(STAMP)
	$(PY) benchmarks/bench_env.py
	$(PY) benchmarks/bench_consensus.py
	$(PY) benchmarks/bench_learning.py

clean:
	rm -rf $(VENV) outputs docs/_build docs/_autosummary
