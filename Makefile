# jaxmorph: `make demo` runs the main job (design -> pattern -> verify of the built-in C-shape
# case at quick resolution, report in out/demo/report.md), `make test` runs the tests.
# Both create .venv (Python >= 3.12) on first use and install jaxmorph into it.

VENV    := .venv
PY      := $(VENV)/bin/python
STAMP   := $(VENV)/.installed
OUT     ?= out/demo

# First Python >= 3.12 found: $(PYTHON) if given, python3.13/3.12 on PATH, pyenv's 3.12, plain python3.
find_python = $(shell for c in "$(PYTHON)" python3.13 python3.12 "env PYENV_VERSION=3.12.1 python3" python3; do \
	[ -n "$$c" ] || continue; \
	if $$c -c 'import sys; sys.exit(0 if sys.version_info >= (3, 12) else 1)' >/dev/null 2>&1; then echo "$$c"; break; fi; \
	done)

.PHONY: demo test bench venv clean

$(STAMP): pyproject.toml
	@py="$(find_python)"; \
	if [ -z "$$py" ]; then \
	  echo "jaxmorph needs Python >= 3.12 (jax 0.12 requires it). Install one (e.g. 'pyenv install 3.12'," >&2; \
	  echo "or your OS package python3.12) and re-run, or pass PYTHON=/path/to/python3.12." >&2; exit 1; fi; \
	if [ ! -x $(PY) ]; then echo "creating $(VENV) with $$py"; $$py -m venv $(VENV) || exit 1; fi; \
	$(PY) -m pip install -q --upgrade pip && \
	$(PY) -m pip install -q -e ".[test,sparse]" && touch $(STAMP)

venv: $(STAMP)

# Byte-compile the package first (only changed files; well under a second): an editable install
# writes no .pyc, and where PYTHONDONTWRITEBYTECODE is set (this project's CI box) every process
# would compile jaxmorph's sources again, ≈ 0.3 s of each import (benchmarks/README.md, session 21).
BYTECODE = $(PY) -m compileall -q jaxmorph

demo: $(STAMP)
	$(BYTECODE)
	$(VENV)/bin/jaxmorph run c-shape --quick -o $(OUT)

# Two workers, one test file per worker (files share compiled functions through module fixtures),
# the heaviest files first (tests/conftest.py, FILE_SECONDS) instead of the most tests first; in
# two parts with fresh workers each (`--part`, tests/conftest.py: compiled code maps accumulate
# in a worker up to the kernel's vm.max_map_count).
# JAXMORPH_TEST_CACHE: the workers share compiled programs through JAX's persistent cache
# (tests/conftest.py; the same kernels for the same small meshes recur across files).
TEST_CACHE ?= $(CURDIR)/.pytest_cache/xla
test: $(STAMP)
	$(BYTECODE)
	JAXMORPH_TEST_CACHE=$(TEST_CACHE) $(PY) -m pytest -q -n 2 --dist loadfile --no-loadscope-reorder --part 1/2 tests && \
	JAXMORPH_TEST_CACHE=$(TEST_CACHE) $(PY) -m pytest -q -n 2 --dist loadfile --no-loadscope-reorder --part 2/2 tests

bench: $(STAMP)
	$(PY) -m pip install -q -e ".[peers]"
	for f in benchmarks/bench_*.py; do $(PY) $$f || exit 1; done

clean:
	rm -rf $(VENV) out .pytest_cache
