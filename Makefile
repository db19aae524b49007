# Two commands on a fresh machine (Python >= 3.10, make):
#   make demo   - set up .venv with the runtime only and run the main job
#   make test   - set up .venv with the dev extras too and run the test suite
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
RUNTIME := $(VENV)/.installed-runtime
DEV := $(VENV)/.installed-dev
PORT ?= 8080

.PHONY: demo test lint clean

# $(call setup,EXTRAS): the venv, the package (editable) with EXTRAS, the QP assembly and the
# collision loops compiled once (Numba caches it on disk, and says so when it compiles; the POE loop is `prepare`'s). setuptools: numba.pycc builds
# the ahead-of-time loop with it, and a venv of Python >= 3.12 has none.
define setup
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet setuptools
	$(PY) -m pip install --quiet -e '.$(1)'
	$(PY) -c "from treeik.solvers import collision_jit, qp_jit; qp_jit.warm_up(); collision_jit.warm_up()"
endef

# Before every run, quick when nothing changed: treeik's bytecode (an editable install writes
# none, and where PYTHONDONTWRITEBYTECODE is set every process would compile each module again:
# 0.04-0.08 s of every solve), and the POE loop, the QP assembly and the collision kernels
# compiled by Numba and built ahead of time for the current sources (a few minutes after a
# change of them; a one-off `treeik solve` or `treeik retarget` then runs them compiled without
# importing Numba: src/treeik/solvers/aot.py). Without a C compiler each says so; the JIT runs.
define prepare
	$(PY) -m compileall -q src
	@$(PY) -c "from treeik.solvers import collision_jit as c, newton_jit as n, qp_jit as q; \
		print(n.build_ahead()); print(q.build_ahead()); print(c.build_ahead())"
endef

# The package and its runtime dependencies only (no pytest, playwright, ruff, hypothesis, ...).
$(RUNTIME): pyproject.toml
	$(call setup,)
	touch $(RUNTIME)

# The dev extras too (tests, linters, the benchmark's peers); they include the runtime.
$(DEV): pyproject.toml
	$(call setup,[dev])
	touch $(RUNTIME) $(DEV)

# The main job: the report's robot in the browser viewer, one draggable gizmo per end-effector.
# Open the printed URL (http://127.0.0.1:8080); Ctrl-C stops it.
demo: $(RUNTIME)
	$(call prepare)
	$(VENV)/bin/treeik drag seed_tree --port $(PORT)

# pytest's exit code 5 ("no tests collected") is not a failure of the suite.
test: $(DEV)
	$(call prepare)
	$(PY) -m pytest $(PYTEST_ARGS); rc=$$?; if [ $$rc -eq 5 ]; then exit 0; fi; exit $$rc

lint: $(DEV)
	$(VENV)/bin/ruff check src tests scripts scenarios
	$(VENV)/bin/ruff format --check src tests scripts scenarios

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis
