# hrl: the two commands a user needs are `make demo` and `make test`.
SHELL := /bin/bash
.DEFAULT_GOAL := help
PY := .venv/bin/python

.PHONY: help setup test test-rust test-envs task-pictures bench-envvec bench-vs device-bench-prep demo learning-curves fuzz fault-suite

help:
	@echo "make setup          idempotent: Debian packages, venv (~/.cache/hrl), build env"
	@echo "make test           setup, then cargo nextest (workspace), pytest envs/ and scripts/tests/"
	@echo "make task-pictures  redraw docs/tasks/*.png (top views and 64x64 views)"
	@echo "make bench-envvec   env steps/s: Rust EnvVec vs a bare Python loop"
	@echo "make bench-vs BASE=REV  agent update time, this checkout vs REV, built side by side, interleaved"
	@echo "make device-bench-prep  the train_step bench for the GPU run (scripts/device_bench.sh)"
	@echo "make demo           train Director and DreamerV3 to a corridor goal from pixels (~20 min); success vs untrained, plots"
	@echo "make learning-curves  3 seeds x 2 agents on the random-target point reach: docs/learning/ (resumable)"
	@echo "make fault-suite    as root: SIGKILL loop (HRL_FAULT_KILLS, HRL_FAULT_SEED), network cut, disk full, failed fsync, bad inputs"
	@echo "make fuzz           cargo fuzz on replay's chunk and batch decoders, FUZZ_SECONDS (300) per target"

setup:
	@bash scripts/setup.sh

test: setup
	# The e2e tests start the binaries; cargo test builds only those of crates with tests/.
	# --tests: the binaries with the features the tests' dev-dependencies turn on, so that
	# nextest reuses this build instead of compiling every dependency a second time.
	cargo build --workspace --bins --tests
	cargo nextest run --workspace --no-fail-fast
	MUJOCO_GL=egl $(PY) -m pytest -q envs/
	$(PY) -m pytest -q -p no:cacheprovider scripts/tests/

test-envs: setup
	MUJOCO_GL=egl $(PY) -m pytest -q envs/

task-pictures: setup
	MUJOCO_GL=egl PYTHONPATH=envs $(PY) -m hrl_envs.pictures docs/tasks

bench-envvec: setup
	cargo bench -p hrl-actor --bench envvec

# PRESETS, AGENTS, ROUNDS, UPDATES, BATCH override the defaults of scripts/bench_vs.py.
bench-vs: setup
	$(PY) scripts/bench_vs.py $(BASE) --presets "$(or $(PRESETS),tiny small)" \
	  --agents "$(or $(AGENTS),dreamerv3 director)" --rounds $(or $(ROUNDS),3) \
	  --updates $(or $(UPDATES),3) --batch $(or $(BATCH),16x64)

# The train_step bench in release, stripped, in .device/ for the GPU run of issue 13
# (scripts/device_bench.sh, on the device machine with .device carried).
device-bench-prep: setup
	$(PY) -c 'import sys; sys.path.insert(0, "scripts"); import bench_vs, shutil, pathlib; \
	  p = pathlib.Path(".device"); p.mkdir(exist_ok=True); \
	  shutil.copy(bench_vs.build_bench(pathlib.Path(".")), p / "train_step")'
	strip .device/train_step
	ls -la .device/train_step

demo: setup
	cargo build --workspace --bins
	bash scripts/demo.sh

learning-curves: setup
	bash scripts/learning_curves.sh

# Not part of `make test`: libFuzzer on replay's decoders of untrusted bytes (fuzz/), built
# with the nightly toolchain in its own target dir; corpus in ~/.cache/hrl/fuzz-corpus/.
FUZZ_SECONDS ?= 300
fuzz: setup
	bash scripts/fuzz.sh $(FUZZ_SECONDS)

# Not part of `make test` (minutes, and root: network namespaces, tc, mount, losetup): the
# kill loop, network, disk-full and fsync-failure tests write their tables to
# docs/fault-suite/*.md; the bad-input suite (also in `make test`) prints its table.
fault-suite: setup
	cargo build --workspace --bins
	mkdir -p docs/fault-suite
	HRL_FAULT_REPORT_DIR=$(CURDIR)/docs/fault-suite cargo nextest run -p hrl-e2e \
	  --test fault_suite --test network_faults --test storage_faults \
	  --run-ignored ignored-only --no-capture
	cargo nextest run -p hrl-replay --test bad_inputs --no-capture
