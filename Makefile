# Two commands on a fresh machine (Python >= 3.10, make):
#   make demo   - set up .venv and run the main job
#   make test   - set up .venv and run the test suite
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
PORT ?= 8080

.PHONY: demo test lint clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	@echo "compiling the POE Newton kernel (once; Numba caches it on disk)"
	$(PY) -c "from treeik.solvers import newton_jit; newton_jit.warm_up()"
	touch $(STAMP)

# The main job: the report's robot in the browser viewer, one draggable gizmo per end-effector.
# Open the printed URL (http://127.0.0.1:8080); Ctrl-C stops it.
demo: $(STAMP)
	$(VENV)/bin/treeik drag seed_tree --port $(PORT)

# pytest's exit code 5 ("no tests collected") is not a failure of the suite.
test: $(STAMP)
	$(PY) -m pytest $(PYTEST_ARGS); rc=$$?; if [ $$rc -eq 5 ]; then exit 0; fi; exit $$rc

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests
	$(VENV)/bin/ruff format --check src tests

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis
