# Two entry points: `make serve` (set up, then run the station) and `make test`.
VENV ?= .venv
PY := $(VENV)/bin/python
HOST ?= 127.0.0.1
PORT ?= 8000

.PHONY: serve test test-slow bench lint setup

# Bytecode is cached (__pycache__/, git-ignored) even where the environment turns it off: each
# test worker and each station process the suite starts would otherwise compile every module
# again, and pytest rewrite the asserts of ~400 test and plugin modules (10 s a process here).
unexport PYTHONDONTWRITEBYTECODE

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test,bench]'
	touch $@

setup: $(VENV)/.installed

serve: setup
	$(PY) -m app serve --host $(HOST) --port $(PORT)

# The files that hold browser tests (each names the marker): the browser run collects only
# these, 1.8 s instead of 3.3 for the whole suite.
BROWSER_TESTS = $(shell grep -l 'mark\.browser' tests/test_*.py)

# Three workers for all but the browser tests, then the browser tests on their own: a Chromium
# beside the other workers' real-time tests starved both (stale links, missed waits). Most of
# the main tier's wall time is waiting (real-time drives, watchdogs), so a third worker on two
# cores overlaps more of it: 88-100 s against 106-117 s on two; beside two busy processes it
# still passed (137-163 s).
test: setup
	$(VENV)/bin/ruff check .
	@# numba's kernels compiled once, before the workers (on a fresh checkout 3.5 min of one
	@# core, which must not count against the first test's timeout on each worker)
	$(PY) -c "from app.ik import warm_up; warm_up()"
	$(PY) -m pytest -q -n 3 --dist loadfile --durations=15 -m "not slow and not browser"
	$(PY) -m pytest -q --durations=5 -m "browser and not slow" $(BROWSER_TESTS)

# The slow tier (the `slow` marker): the wheel installed in a fresh venv, the benchmarks run end
# to end. Minutes each, so not in `make test`; CI runs both.
test-slow: setup
	$(PY) -c "from app.ik import warm_up; warm_up()"
	$(PY) -m pytest -q --durations=10 -m slow

bench: setup
	$(PY) -m app bench --quick
