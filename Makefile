# nav_tune developer entry points. `make demo` and `make test` do all set-up
# on a fresh machine (Python 3.10+, a C++17 compiler; everything else from PyPI).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.nav_tune-installed
SOURCES_CPP := $(wildcard cpp/include/nav_tune/*.hpp cpp/include/nav_tune/*/*.hpp cpp/include/nav_tune/*/*/*.hpp cpp/src/*.cpp)
CPP_TESTS   := $(wildcard tests/cpp/*.cpp)

.PHONY: demo test test-latest lock lint format check-wheel fuzz bench golden sample-capture clean

# Every package at the version pinned in constraints.txt (`make lock` refreshes the pins).
$(STAMP): pyproject.toml constraints.txt CMakeLists.txt $(SOURCES_CPP)
	$(PYTHON) tools/lock.py install --venv $(VENV)
	touch $(STAMP)

## The main job on the built-in default: simulate a flight with known injected errors, decode
## it, replay it with the configuration a user starts from, smooth it, tune it, replay the
## tuned configuration, and print what tuning found against what was injected (build/demo/).
demo: $(STAMP)
	$(BIN)/nav-tune demo -o build/demo

## The whole test suite: lint, type checks, formatting, unit and property tests.
test: $(STAMP) lint
	$(BIN)/python -m pytest -q

## pytest once against the newest versions pyproject.toml's ranges allow (build/latest/.venv);
## says which pins moved. Informational: the pinned `make test` is the gate.
test-latest:
	$(PYTHON) tools/lock.py latest

## Refresh constraints.txt to the newest allowed versions (then `make test` and commit).
lock:
	$(PYTHON) tools/lock.py refresh

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	bash tools/typecheck.sh
	$(BIN)/mypy --strict tools/lock.py
	$(BIN)/clang-format --dry-run --Werror $(SOURCES_CPP) $(CPP_TESTS)

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .
	$(BIN)/clang-format -i $(SOURCES_CPP) $(CPP_TESTS)

## Build the wheel, install it into a fresh venv, import every module, type-check against it.
check-wheel: $(STAMP)
	bash tools/check_wheel.sh

## Short coverage-guided fuzz run of every decoder (atheris).
fuzz: $(STAMP)
	$(BIN)/python fuzz/fuzz_decoders.py -atheris_runs=$${FUZZ_RUNS:-20000} -max_len=4096

bench: $(STAMP)
	$(BIN)/python bench/bench_decoders.py
	$(BIN)/python bench/bench_replay.py
	$(BIN)/python bench/bench_smoother.py
	$(BIN)/python bench/bench_play.py

## Regenerate the replay golden file after an intended numerical change (commit the diff).
golden: $(STAMP)
	$(BIN)/python tools/make_replay_golden.py tests/golden/replay_fig18.json

## Regenerate examples/sample_capture.mcap (a test checks it is up to date).
sample-capture: $(STAMP)
	$(BIN)/python tools/make_sample_capture.py examples/sample_capture.mcap

clean:
	rm -rf build dist $(VENV) .mypy_cache .ruff_cache .pytest_cache .hypothesis
