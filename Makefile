# Two commands on a fresh machine: `make run` and `make test`.
VENV   ?= .venv
# Windows (make from Git for Windows or MSYS2): a venv keeps its programs in Scripts, as .exe.
# Without make there, see the README's "Windows without make".
ifeq ($(OS),Windows_NT)
PYTHON ?= py -3.11
BIN    := $(VENV)/Scripts
EXE    := .exe
else
PYTHON ?= python3
BIN    := $(VENV)/bin
EXE    :=
endif
STAMP  := $(VENV)/.installed

.PHONY: run test test-quick test-hardware test-repeat bench bench-check bench-baseline lint install clean demo screenshots

$(BIN)/python$(EXE):
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python$(EXE)
	$(BIN)/python -m pip install -e '.[test,dev]'
	touch $(STAMP)

install: $(STAMP)

run: $(STAMP)
	$(BIN)/swarm-study gui --simulated

# The suite in TEST_WORKERS processes (pytest-xdist; each test file's tests stay in one process,
# with its own QApplication); TEST_WORKERS=0 runs it in this process. test-quick is the edit
# loop: the tests not marked slow or gui.
TEST_WORKERS ?= 2
PYTEST_XDIST := $(if $(filter-out 0,$(TEST_WORKERS)),-n $(TEST_WORKERS) --dist loadfile,)
test: $(STAMP)
	QT_QPA_PLATFORM=offscreen $(BIN)/python -m pytest -q $(PYTEST_XDIST)

test-quick: $(STAMP)
	QT_QPA_PLATFORM=offscreen $(BIN)/python -m pytest -q $(PYTEST_XDIST) -m "not slow and not gui"

# Opt-in tests against real devices and runtimes (tests/hardware): the OpenXR session against
# the runtime XR_RUNTIME_JSON names, with the core validation layer (docs/openxr-runtime.md).
# Asked to test the hardware, it fails (non-zero, saying why) when there is none to test: no
# XR_RUNTIME_JSON, a manifest that does not exist, a missing validation layer.
test-hardware: $(STAMP)
	@if [ -z "$$XR_RUNTIME_JSON" ]; then \
	  echo "test-hardware: XR_RUNTIME_JSON is not set, so there is no OpenXR runtime to test; point it at a runtime manifest (docs/openxr-runtime.md)" >&2; exit 2; fi
	@if [ ! -f "$$XR_RUNTIME_JSON" ]; then \
	  echo "test-hardware: XR_RUNTIME_JSON names $$XR_RUNTIME_JSON, which does not exist" >&2; exit 2; fi
	QT_QPA_PLATFORM=offscreen $(BIN)/python -m pytest -q --hardware tests/hardware

# The whole suite N times (default 10); prints the count and fails unless every pass passed.
N ?= 10
test-repeat: $(STAMP)
	@passed=0; for i in $$(seq 1 $(N)); do \
	  if QT_QPA_PLATFORM=offscreen $(BIN)/python -m pytest -q $(PYTEST_XDIST) -p no:cacheprovider > .test-repeat-$$i.log 2>&1; \
	  then passed=$$((passed + 1)); echo "pass $$i/$(N): ok ($$(tail -n 1 .test-repeat-$$i.log))"; rm -f .test-repeat-$$i.log; \
	  else echo "pass $$i/$(N): FAILED, see .test-repeat-$$i.log ($$(tail -n 1 .test-repeat-$$i.log))"; fi; \
	done; echo "test-repeat: $$passed of $(N) passes"; test $$passed -eq $(N)

# Benchmarks (docs/design.md section 11). Each run writes $(BENCH_RESULTS) and fails when a figure
# misses its bar; bench-check also fails when a ratio got worse than the committed baseline by
# more than BENCH_TOLERANCE (a fraction); bench-baseline stores this run's ratios as the
# baseline. BENCH picks modules (default all), e.g. `make bench-check BENCH=bench_cli`.
BENCH ?=
BENCH_RESULTS ?= bench-results.json
BENCH_BASELINE ?= benchmarks/baseline.json
BENCH_TOLERANCE ?= 0.3
BENCH_RUN = QT_QPA_PLATFORM=offscreen $(BIN)/python -m benchmarks --out $(BENCH_RESULTS)

bench: $(STAMP)
	$(BENCH_RUN) $(BENCH)

bench-check: $(STAMP)
	$(BENCH_RUN) --baseline $(BENCH_BASELINE) --tolerance $(BENCH_TOLERANCE) $(BENCH)

bench-baseline: $(STAMP)
	$(BENCH_RUN) --write-baseline $(BENCH_BASELINE) $(BENCH)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports
	$(BIN)/mypy

demo: $(STAMP)
	$(BIN)/swarm-study demo --out demo-out

screenshots: $(STAMP)
	QT_QPA_PLATFORM=offscreen $(BIN)/python -m app.screenshots docs/screenshots

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
