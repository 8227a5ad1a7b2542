# softsmc: two commands do everything on a fresh clone (Python 3.11 + pip).
PY      ?= python3.11
VENV    := .venv
VPY     := $(VENV)/bin/python
STAMP   := $(VENV)/.installed
PYTEST_ARGS ?=
# the suite runs on 2 worker processes (pytest-xdist), a test file per worker at a time (its module fixtures
# built once); PYTEST_WORKERS= (empty) runs it in this one process
PYTEST_WORKERS ?= -n 2 --dist loadfile

.PHONY: reproduce test test-all test-slow test-time bench lint calibrate-sample wheel check-wheel clean help screenshots explain explain-planted explain-experiment \
        firmware firmware-test firmware-bench

help:
	@echo "make reproduce         create .venv, install, regenerate the simulation study into results/simulation"
	@echo "make test              create or reuse .venv, run ruff and the default suite (slow tests excluded; 2 workers)"
	@echo "make test-all          ruff and the full suite, the full-length end-to-end runs (marker slow) included"
	@echo "make test-slow         the same as make test-all (its older name)"
	@echo "make test-time         time the default suite, cold then warm numba cache -> docs/performance.md (Test suite)"
	@echo "make lint              ruff only"
	@echo "make bench             benchmarks -> docs/performance.md (installs the bench extra)"
	@echo "make explain           fit the unreported settings to Table 2 (results/explain) -> docs/explain summaries"
	@echo "make explain-planted   feed the search planted answers (results/explain-planted) -> docs/explain/planted.*"
	@echo "make explain-experiment  the twin search of explain --experiment (results/explain-experiment) -> docs/explain"
	@echo "make calibrate-sample  calibrate the committed sample session into results/calibration-sample"
	@echo "make wheel             build the wheel (data included) into build/dist"
	@echo "make check-wheel       build it, install it into a fresh venv and run the study from an empty folder"
	@echo "make clean             remove results/, .pytest_cache and the numba cache"
	@echo "make screenshots       every recording tab in the real viewer under Xvfb -> results/screenshots, docs' few -> docs/img"
	@echo "make firmware          the STM32F103 image -> build/firmware/softsmc-f103.{elf,bin,hex} (installs the toolchain as root)"
	@echo "make firmware-bench    instructions and Cortex-M3 cycles per 1 ms tick of the core (QEMU trace, firmware/tools/m3cycles.py)"
	@echo "make firmware-test     the C core under UBSan+ASan: its unit tests, the protocol vectors, the twin-driven fault tests"
	@echo "make help              this list"

$(VPY):
	$(PY) -m venv $(VENV)

$(STAMP): $(VPY) pyproject.toml
	$(VPY) -m pip install --quiet --upgrade pip
	$(VPY) -m pip install --quiet -e ".[test]"
	@touch $(STAMP)

reproduce: $(STAMP)
	$(VPY) -m study simulate --out results/simulation

test: $(STAMP)
	$(VENV)/bin/ruff check softsmc study calibration benchmarks tests
	$(VPY) -m pytest -m "not slow" $(PYTEST_WORKERS) $(PYTEST_ARGS)

test-all: $(STAMP)
	$(VENV)/bin/ruff check softsmc study calibration benchmarks tests
	$(VPY) -m pytest $(PYTEST_WORKERS) $(PYTEST_ARGS)

test-slow: test-all

test-time: $(STAMP)
	$(VPY) benchmarks/suite_time.py --cold-and-warm $(PYTEST_WORKERS) $(PYTEST_ARGS)

bench: $(STAMP)
	$(VPY) -m pip install --quiet -e ".[test,bench]"
	$(VPY) benchmarks/run.py

lint: $(STAMP)
	$(VENV)/bin/ruff check softsmc study calibration benchmarks tests

# the committed summaries of docs/reproduction.md ("What it takes to reproduce the printed numbers"):
# the staged search (each scheme alone, then the shared configuration: TPE, least squares, blocks, polish, sparse
# chains), all targets and the angle column alone. The two runs go side by side, the angle run on one evaluation
# thread: one run alone keeps about 1.5 of the 2 cores busy (its Python between the batched evaluations is serial).
# A run's trials depend on its seed, not on the load or the thread count, so the results are those of the runs one
# after the other (checked file for file). Both must succeed.
EXPLAIN_ARGS ?= --trials 100 --seed 0
explain: $(STAMP)
	$(VPY) -m study explain $(EXPLAIN_ARGS) --out results/explain --quiet & all=$$!; \
	$(VPY) -m study explain $(EXPLAIN_ARGS) --workers 1 --targets rmse_angle_deg --out results/explain-angle \
	    --quiet; angle=$$?; wait $$all; test $$? -eq 0 -a $$angle -eq 0
	mkdir -p docs/explain
	cp results/explain/best.toml results/explain/best_plausible.toml results/explain/fit.csv \
	    results/explain/fit_plausible.csv results/explain/fit_per_scheme.csv results/explain/mechanisms.csv \
	    results/explain/summary.md docs/explain/
	cp results/explain/figures/convergence.png results/explain/figures/fig6_best_vs_reference.png \
	    results/explain/figures/mechanisms.png docs/explain/
	cp results/explain-angle/fit.csv docs/explain/angle_fit.csv
	cp results/explain-angle/fit_per_scheme.csv docs/explain/angle_fit_per_scheme.csv
	cp results/explain-angle/fit_plausible.csv docs/explain/angle_fit_plausible.csv
	cp results/explain-angle/summary.md docs/explain/angle_summary.md

# the committed planted-answer summary of docs/reproduction.md (what the search can find; issue 21)
explain-planted: $(STAMP)
	$(VPY) -m study explain-planted --trials 100 --seed 0 --out results/explain-planted --quiet
	mkdir -p docs/explain
	cp results/explain-planted/planted.csv results/explain-planted/planted.md docs/explain/

# the committed summaries of docs/experiment.md ("What it takes to reproduce the printed experiment RMSEs");
# about 4 CPU-seconds per trial plus a ~110-run stiffness sweep
EXPLAIN_EXPERIMENT_ARGS ?= --trials 120 --seed 0 --workers 2
explain-experiment: $(STAMP)
	$(VPY) -m study.explain.experiment $(EXPLAIN_EXPERIMENT_ARGS) --out results/explain-experiment
	mkdir -p docs/explain
	cd results/explain-experiment && cp experiment_sweep.csv experiment_fit.csv experiment_thresholds.csv \
	    experiment_plausibility.csv experiment_ecoflex.csv experiment_best_trials.csv ../../docs/explain/
	cp results/explain-experiment/experiment_stiffness.png docs/img/explain_experiment_stiffness.png

calibrate-sample: $(STAMP)
	$(VPY) -m calibration run data/samples/calibration/video.avi data/samples/calibration/sensor.csv --branches --out results/calibration-sample

# needs xvfb xauth mesa-vulkan-drivers (Debian); skips, saying why, without them
screenshots: $(STAMP)
	$(VPY) -m study.screenshots --out results/screenshots --docs docs/img

# stale build/lib files would end up in the wheel: start from an empty build
wheel: $(STAMP)
	rm -rf build/lib build/bdist.* build/dist
	$(VPY) -m pip wheel --no-deps --quiet -w build/dist .
	@ls build/dist/softsmc-*.whl

check-wheel: $(STAMP)
	$(VPY) -m pytest tests/test_packaging.py $(PYTEST_ARGS)

clean:
	rm -rf results .pytest_cache
	find softsmc -path "*/__pycache__/numba-*" -prune -exec rm -rf {} +

# ---------------------------------------------------------------- firmware (docs/firmware.md)
FW_OUT := $(CURDIR)/build/firmware

firmware:
	firmware/tools/ensure-toolchain.sh
	$(MAKE) --no-print-directory -C firmware f103 qemu OUT=$(FW_OUT)

firmware-bench:
	firmware/tools/ensure-toolchain.sh
	$(MAKE) --no-print-directory -s -C firmware bench OUT=$(FW_OUT)

# the host build of the core under UBSan and ASan: its unit tests (the protocol's vectors), then the Python
# tests that drive the same core through ctypes (vectors, lockstep, every pty fault test run on the C core) with
# the sanitized library (no test here imports matplotlib: ASan's C++ exception interceptor aborts in it)
firmware-test: $(STAMP)
	$(MAKE) --no-print-directory -C firmware host-tests OUT=$(FW_OUT)
	$(FW_OUT)/core-tests-host
	SOFTSMC_CCORE_SANITIZE=1 ASAN_OPTIONS=detect_leaks=0 LD_PRELOAD=$$(gcc -print-file-name=libasan.so) \
	    $(VPY) -m pytest -p no:cacheprovider tests/firmware/test_ccore.py tests/firmware/test_cemulator.py \
	    tests/study/rig/test_faults_pty.py -k "ccore or cemulator" -m "slow or not slow" -q $(PYTEST_ARGS)
