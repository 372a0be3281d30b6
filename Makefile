# harvest: every command a user or CI needs. `make demo` and `make test` work on a fresh clone.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
# Exact pins live here, not in pyproject (which keeps loose ranges): these wheels install offline,
# and the CPU-only torch 2.13.0 wheel breaks torchvision (`operator torchvision::nms does not exist`).
TORCH_PINS := torch==2.14.1 torchvision==0.29.1
# Two installs: what `make demo` and `make app` need (torch, Ultralytics, the app: .[yolo,app]), and
# on top of it what `make test` needs (test tools, Jupyter, Playwright, the edge exporters ONNX /
# OpenVINO / NCNN and NNCF's INT8, psycopg for the catalogue: .[test,edge,int8,pg]). Sizes measured: README, Development.
STAMP  := $(VENV)/.installed
TEST_STAMP := $(VENV)/.installed-test
BENCH_STAMP := $(VENV)/.installed-bench
# GB free this disk needs for each install (the venv, and pip's unpacking beside it)
BASE_GB := 8
TEST_GB := 2
export YOLO_OFFLINE := true
export YOLO_AUTOINSTALL := false
export YOLO_CONFIG_DIR := $(CURDIR)/.yolo

.PHONY: venv demo test bench lint model model-sds browser postgres app clean help loop bench-order prior bench-tracks bench-catalog

help:
	@echo "make demo   create .venv, install what the demo and the app need, run the merge demo on a generated scene"
	@echo "make app    the review app (the same install as make demo)"
	@echo "make test   install the test tools and edge exporters too, and run the whole test suite"
	@echo "make bench  benchmarks: merge vs SAHI and supervision, the merge against its peers on real frames, recording per format, tiles, the app, the mission log (slow)"
	@echo "make lint   ruff"
	@echo "make model  rebuild the bundled demo model (models/harvest-demo.pt, ~15 min on CPU)"
	@echo "make model-sds  build models/harvest-sds.pt from the shared SeaDronesSee (two recipes, 32 min measured on 2 CPU cores)"
	@echo "make prior  refit models/harvest-sds.order.json, the review order's prior for the bundled real-footage model (about 4 min on 2 CPU cores)"
	@echo "make bench-order  the learned review order vs recorded, random, heuristic and oracle orders on real frames, and the model B each buys (ORDER_ARGS=...)"
	@echo "make bench-tracks  review by track (tracks, track actions, carried boxes) vs frame by frame on real video, and the trackers' settings (TRACKS_ARGS=...)"
	@echo "make bench-catalog  the PostgreSQL catalogue under 8 reviewers at 1,000,000 frames, beside the TinyDB log at 100,000, and sync (CATALOG_ARGS=...)"
	@echo "make loop   the loop on real frames end to end: models A and B, two seeds (25 min measured alone on 2 CPU cores; LOOP_ARGS=...)"

# $(call disk_warning,GB,what): a warning when this disk has less free than that
disk_warning = @free=$$(df -Pk . | awk 'NR==2 {print int($$4 / 1048576)}'); [ "$$free" -ge $(1) ] || \
	  echo "warning: $$free GB free on this disk; $(2) needs about $(1) GB (pip stops with 'No space left on device')"

$(STAMP): pyproject.toml Makefile
	$(call disk_warning,$(BASE_GB),.venv)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q $(TORCH_PINS)
	$(BIN)/python -m pip install -q -e '.[yolo,app]'
	touch $@

# the torch pins again, so that the resolver keeps them while it adds the exporters; then the merge's
# peers, which harvest evaluate and tests/test_peers.py run (without their declared deps: see below)
$(TEST_STAMP): $(STAMP)
	$(call disk_warning,$(TEST_GB),the test install)
	$(BIN)/python -m pip install -q $(TORCH_PINS) -e '.[test,edge,int8,pg]'
	$(BIN)/python -m pip install -q --no-deps 'sahi>=0.11' 'ensemble-boxes>=1.0.9'
	touch $@

venv: $(STAMP)

demo: venv
	$(BIN)/harvest demo
	@echo "harvest is installed in $(VENV)/: run '. $(VENV)/bin/activate' in your shell first (or call $(BIN)/harvest)"

app: venv
	$(BIN)/harvest app

# The browser test drives Debian's Chromium (never a downloaded browser); install it when missing.
browser:
	@command -v chromium >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null; \
	  else echo "note: chromium missing and not root; the browser test will be skipped"; fi; }

# The catalogue's tests start their own PostgreSQL server (tests/pg.py) from Debian's package; install
# it when missing (as root), else the tests that need it are skipped, saying what to install.
PG_BIN := $(firstword $(wildcard /usr/lib/postgresql/*/bin/initdb) $(shell command -v initdb 2>/dev/null))
postgres:
	@[ -n "$(PG_BIN)" ] || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq postgresql >/dev/null; \
	  else echo "note: PostgreSQL missing and not root (apt-get install -y postgresql); the catalogue tests will be skipped"; fi; }

# Two workers, each taking whole test files (their module fixtures stay one per file); PYTEST_ARGS=-n0
# runs it in one process. Half the suite waits on browsers, servers and disks, so two workers on two cores
# take about 0.6 of one's time.
PYTEST_ARGS ?= -n 2 --dist loadfile
test: $(TEST_STAMP) browser postgres
	$(BIN)/python -m pytest -q $(PYTEST_ARGS)

lint: $(TEST_STAMP)
	$(BIN)/ruff check harvest tests bench app

# SAHI declares GUI opencv-python, which clashes with the headless OpenCV Ultralytics uses; its
# merge code needs neither, so it goes in without its declared dependencies. ensemble-boxes declares
# numba (and pandas) for methods the study does not use: harvest.evaluate.peers loads its WBF module alone.
# The test install has them too, so that the suite runs the peers' own code (tests/test_peers.py).
$(BENCH_STAMP): $(TEST_STAMP)  # bench/record_cost.py runs SAHI's sliced prediction
	$(BIN)/python -m pip install -q 'supervision>=0.20' fire click requests
	touch $@

bench: $(BENCH_STAMP)
	$(BIN)/python bench/merge.py
	$(BIN)/python bench/merge_peers.py
	$(BIN)/python bench/record.py
	$(BIN)/python bench/record_cost.py
	$(BIN)/python bench/reduced_decode.py
	$(BIN)/python bench/tiles.py
	$(BIN)/python bench/app.py
	$(BIN)/python bench/store.py
	$(BIN)/python bench/review_pace.py

model: venv
	$(BIN)/python -m harvest.model.demo

# A model for real footage, built with harvest ingest / export / train / evaluate (harvest/model/sds.py).
model-sds: venv
	$(BIN)/python -m harvest.model.sds $(MODEL_SDS_ARGS)

clean:
	rm -rf $(VENV) .yolo .pytest_cache .ruff_cache datasets/demo

# The loop on real frames, measured end to end (bench/loop_real.py): seed model -> record -> simulated
# operator -> retrained model, on the shared SeaDronesSee; 25 min measured alone on 2 CPU cores, never part of `make test`.
loop: venv
	$(BIN)/python bench/loop_real.py $(LOOP_ARGS)

# The review order's prior of the bundled real-footage model (bench/order_prior.py): its training and validation
# frames recorded with it and reviewed by the simulated operator, the fit written as models/harvest-sds.order.json
# and named in its card; run it after make model-sds.
prior: venv
	$(BIN)/python bench/order_prior.py $(PRIOR_ARGS)

# The learned review order measured on real frames (bench/review_order.py): the effort curve and operator
# time of each order on make loop's new mission, and model B trained on the first 25 % in the learned and in
# random order; trains model A once and B six times (46 min measured on 2 cores); never part of `make test`.
# ORDER_ARGS=--prior-only: the bundled model's prior on the held-out test half only, no training (minutes).
bench-order: venv
	$(BIN)/python bench/review_order.py $(ORDER_ARGS)

# Review by track against review frame by frame on real video (bench/track_review.py): three recordings of
# the shared SeaDronesSee North Sea video (the bundled model, and make loop's model A, trained once and
# cached with the recordings under the temp folder), the trackers' settings chosen on the held-out part's
# val half and reported on its test half; at most 30 min on 2 CPU cores; never part of `make test`.
bench-tracks: venv
	$(BIN)/python bench/track_review.py $(TRACKS_ARGS)

# The catalogue under a team (bench/catalog.py): a PostgreSQL server of its own, 1,000,000 frames in 100
# missions replicated from the shared SeaDronesSee's real records, 8 reviewer processes; never part of make test
bench-catalog: $(TEST_STAMP) postgres
	$(BIN)/python bench/catalog.py $(CATALOG_ARGS)
