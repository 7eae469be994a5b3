# Every target creates the virtual environment if it is missing, installs the project, then runs.
# VENV can point outside the clone (CI reuses one): `make test VENV=/path/to/venv`. `docs`,
# `lint`, `demo`, `bench` and `clean` never reinstall or delete a VENV holding another clone.
VENV ?= .venv
PYTHON_BOOTSTRAP ?= python3.11
PY := $(VENV)/bin/python
STAMP := $(VENV)/.csar_torchrl-installed

# The clone whose editable install VENV holds (written by the $(STAMP) rule below).
INSTALLED_FOR := $(shell cat $(STAMP) 2>/dev/null)

# A shared VENV may hold an editable install of another clone: `venv`, `install` and `test`
# reinstall it for this one (CI runs each fresh clone against one shared VENV, .ci/run).
ifneq ($(INSTALLED_FOR),$(CURDIR))
.PHONY: $(STAMP)
endif

# `docs`, `lint`, `demo`, `bench` and `clean` never reinstall (or delete) a VENV that is not
# this clone's own: one that exists outside the clone without a stamp naming this clone. There
# they run this clone's code with PYTHONPATH and install nothing. A missing VENV is created for
# this clone; one inside the clone, or stamped with it, is this clone's.
ifeq ($(wildcard $(PY)),)
OWN_VENV := yes
else ifeq ($(INSTALLED_FOR),$(CURDIR))
OWN_VENV := yes
else ifneq ($(filter $(CURDIR)/%,$(abspath $(VENV))),)
OWN_VENV := yes
endif
ifdef OWN_VENV
USE_VENV := $(STAMP)
RUN :=
else
USE_VENV := foreign-venv-notice
RUN := PYTHONPATH="$(CURDIR)$${PYTHONPATH:+:$$PYTHONPATH}"
endif

.PHONY: venv install test demo lint docs bench clean foreign-venv-notice

venv: $(STAMP)

# torch/torchvision are pinned explicitly first: an unpinned torch may pull another build.
$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON_BOOTSTRAP) -m venv $(VENV)
	$(if $(filter-out $(CURDIR),$(INSTALLED_FOR)),@echo "make: reinstalling $(CURDIR) into \
	$(VENV) (it held $(INSTALLED_FOR))")
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.14.1 torchvision==0.29.1
	$(PY) -m pip install --quiet -e ".[dev]"
	@echo "$(CURDIR)" > $(STAMP)

install: $(STAMP)

foreign-venv-notice:
	@echo "make: $(VENV) holds $(or $(INSTALLED_FOR),an install this Makefile did not make);" \
	"running this clone ($(CURDIR)) with PYTHONPATH, installing nothing (make install: reinstall)"

# TEST_JOBS pytest-xdist workers (TEST_JOBS=0: serial, in this process). loadgroup keeps the tests
# marked xdist_group("distributed") (several ranks each, on 127.0.0.1) on one worker, one at a time.
TEST_JOBS ?= 2

test: $(STAMP)
	$(PY) -m pytest -q -n $(TEST_JOBS) --dist loadgroup tests --doctest-modules csar_torchrl

# The default run, with a frozen greedy learning curve of the real agent on held-out real-cell
# cubes at step 0 and every 30 steps (cylinders and novel shapes at the end): printed and
# plotted (plots/frozen_vs_online.png). Evaluating never changes the training trajectory.
DEMO_FROZEN := frozen_eval.every=30 frozen_eval.object_sets=[cubes] \
	frozen_eval.final_object_sets=[cylinders,novel] frozen_eval.num_scenes=10 \
	frozen_eval.picks_per_scene=4

demo: $(USE_VENV)
	$(RUN) $(PY) recipes/csar.py $(DEMO_FROZEN)

lint: $(USE_VENV)
	$(PY) -m ruff check csar_torchrl tests recipes benchmarks

# The API reference is built from the docstrings; any Sphinx warning fails the build.
docs: $(USE_VENV)
ifdef OWN_VENV
	$(PY) -m pip install --quiet -e ".[docs]"
else
	@$(PY) -c "import sphinx, myst_parser" 2>/dev/null || { echo "docs: $(VENV) lacks sphinx" \
	"/ myst-parser; add them alone ($(PY) -m pip install 'sphinx>=7' 'myst-parser>=2')" \
	"or use a VENV of this clone's own (make docs VENV=.venv)" >&2; exit 1; }
endif
	rm -rf docs/_autosummary  # generated: stubs of moved or renamed modules would fail -W
	$(RUN) $(PY) -m sphinx -W --keep-going -b html docs docs/_build/html
	@echo "docs: docs/_build/html/index.html"

bench: $(USE_VENV)
	$(RUN) $(PY) benchmarks/bench_env.py
	$(RUN) $(PY) benchmarks/bench_consensus.py
	$(RUN) $(PY) benchmarks/bench_learning.py

clean:
	rm -rf $(if $(OWN_VENV),$(VENV)) outputs docs/_build docs/_autosummary
