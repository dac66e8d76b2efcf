# The two commands of the README, and the set-up they share. Nothing else is needed on a fresh
# machine with Python 3.10+: `make main` installs and runs the main job, `make test` installs and
# runs the tests.

PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install main test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# torch first and pinned: 2.13.0 is the CPU build on this machine's disk (see pyproject.toml).
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

# The main job on the embedded default (SQLite, no server).
main: install
	$(BIN)/acpstudy run --task InvertedPendulum-v5 --method acp --seed 0

# The whole test suite; PostgreSQL tests run when ACPSTUDY_TEST_POSTGRES_URL is set (.ci/run sets it).
test: install
	$(BIN)/python -m pytest -q -ra

lint: install
	$(BIN)/ruff check acpstudy tests benchmarks
	$(BIN)/mypy acpstudy

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache
