# Two commands do everything on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
MOCAP  := $(VENV)/bin/mocap
DEMO   := demo/session

.PHONY: install demo demo-video test test-fast bench bench-docs bench-quick bench-long clean

$(VENV)/.installed: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test,clients,cluster]'
	touch $@

install: $(VENV)/.installed

demo: install
	rm -rf $(DEMO)
	$(MOCAP) synth $(DEMO) --seed 1 --trials 3
	$(MOCAP) calibrate $(DEMO)/calib
	$(MOCAP) triangulate $(DEMO)/trial_01
	$(MOCAP) run pipelines/joint-inputs.toml $(DEMO)/trial_* --jobs 2

# The whole chain from video: rendered cube and trial -> digitize -> calibrate -> pipeline.
# synth also writes the 2D points it projected; digitize replaces them with those it finds
# in the videos (--overwrite: it never replaces a points2d.csv unasked).
demo-video: install
	rm -rf demo/video-session
	$(MOCAP) synth demo/video-session --seed 2 --duration 4 --video --video-codec MJPG
	$(MOCAP) digitize demo/video-session/calib --calibration --overwrite
	$(MOCAP) calibrate demo/video-session/calib
	$(MOCAP) digitize demo/video-session/trial_01 --overwrite
	$(MOCAP) run pipelines/joint-inputs.toml demo/video-session/trial_01

# Two pytest workers (pytest-xdist; the machine's cores), work stealing so a slow test at the end
# does not leave one worker idle; the 15 slowest tests are listed so a change sees what it made slow.
# One BLAS thread per worker: the workers already take the cores, and a threaded BLAS in each
# made them fight over them (the 2000-frame wand bundle: 12 s alone, 77 s in a loaded run).
TEST_JOBS ?= auto
test: install
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 \
	$(PY) -m pytest -q -n $(TEST_JOBS) --dist worksteal --durations=15

# Everything but the tests marked slow (end-to-end runs, Monte Carlo, video): under 30 s idle.
test-fast: install
	$(PY) -m pytest -q -m "not slow"

# Every bench script whose figures README.md and docs/ quote, one after another in one sitting
# (about 22 minutes on an idle 2-core machine): bench/results/<UTC date>-<rev>.txt (the log),
# .json (the record: date, machine, every step's output and times) and .md (its tables).
# bench-docs: rewrite README's bench blocks from the newest full record (no hand-edited numbers).
# bench-quick (or `make bench BENCH_QUICK=1`): every script at its smallest size, about
# 2.5 minutes, a check that the scripts and the runner work (its figures mean nothing).
# bench-long: the configurations too long for `make bench` (bench/dynamics.py, every method and mode).
# bench/README.md says what each step measures and against what.
bench: install
	$(PY) bench/run_all.py $(if $(filter-out 0,$(BENCH_QUICK)),--quick)

bench-docs: install
	$(PY) bench/run_all.py --update-docs

bench-quick: install
	$(PY) bench/run_all.py --quick

bench-long: install
	$(PY) bench/run_all.py --profile long

clean:
	rm -rf demo .pytest_cache
