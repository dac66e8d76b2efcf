# The two commands of the README, and the set-up they share. Nothing else is needed on a fresh
# machine with Python 3.10+: `make main` installs and runs the main job, `make test` installs and
# runs the tests.

PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install system-deps main test test-all lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# torch first and pinned: 2.13.0 is the CPU build on this machine's disk (see pyproject.toml).
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

# Debian packages the tests use where they exist: a headless browser for the dashboard test and
# docker-compose to validate docker/compose.yaml. Installed when missing and apt-get can run (root);
# otherwise those tests skip with the reason.
SYSTEM_DEPS := chromium chromium-driver docker-compose
system-deps:
	@if command -v apt-get >/dev/null && [ "$$(id -u)" = 0 ] && \
	   ! (command -v chromium && command -v chromedriver && command -v docker-compose) >/dev/null; then \
	  echo "installing $(SYSTEM_DEPS) (apt-get)"; \
	  (apt-get install -y -qq $(SYSTEM_DEPS) >/dev/null 2>&1 || \
	   (apt-get update -qq && apt-get install -y -qq $(SYSTEM_DEPS) >/dev/null 2>&1)) || \
	  echo "could not install $(SYSTEM_DEPS): the browser and compose tests will skip"; \
	fi

# The main job on the embedded default (SQLite, no server): a small study of each of the four
# methods on InvertedPendulum-v5 (4 trials of 2 seeds, 2 workers), then Table I from the best
# trials re-evaluated on 3 fresh seeds, the figures, and the command that opens the dashboard.
# Running it again resumes the studies (they already hold 4 trials) and re-exports.
MAIN_STORAGE := sqlite:///acpstudy.db
MAIN_STUDY   := --task InvertedPendulum-v5 --storage $(MAIN_STORAGE) --workers 2 --n-trials 4 --seeds 2 --budget 30000
main: install
	for method in np ap pirl acp; do $(BIN)/acpstudy study run $(MAIN_STUDY) --method $$method || exit 1; done
	$(BIN)/acpstudy export --storage $(MAIN_STORAGE) --out acpstudy-report --workers 2
	@echo "Browse the studies: $(BIN)/acpstudy dashboard --storage $(MAIN_STORAGE)   (then open http://127.0.0.1:8080)"

# The tests CI runs: everything but the slow tier, and of that the integration tests (real worker
# processes on SQLite and PostgreSQL, the console script, ACP end to end on Hopper). PostgreSQL tests
# run when ACPSTUDY_TEST_POSTGRES_URL is set (.ci/run sets it). `make test-all`: the slow tier too.
# Both run in TEST_WORKERS pytest-xdist processes (2, this machine's cores; TEST_WORKERS=0: one process).
TEST_WORKERS ?= 2
test: install system-deps
	$(BIN)/python -m pytest -q -ra --durations=25 -n $(TEST_WORKERS) -m "not slow or integration"

test-all: install system-deps
	$(BIN)/python -m pytest -q -ra -n $(TEST_WORKERS)

# ruff, and mypy --strict on the package (strict = true in pyproject.toml); .ci/run runs it first.
lint: install
	$(BIN)/ruff check acpstudy tests benchmarks
	$(BIN)/mypy --strict acpstudy

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache
