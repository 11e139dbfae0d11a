# The two commands of the README. Both set up .venv on first use (CPU torch from the
# local wheel, then the project with every extra), then run.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: setup browser demo test lint bench

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

# The browser test's Chromium (tests/test_dashboard.py), Debian's package, installed as root
# with apt-get; where that cannot be done the test skips and says so. `make test` runs it first.
browser:
	@command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 || { \
		if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
			apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium \
				|| echo "chromium could not be installed: the browser test will skip"; \
		else echo "no chromium, and no apt-get as root to install it: the browser test will skip"; \
		fi; }

# The demo runs the trigger this project recommends, the deadline mode on the drag clock;
# `make demo DEMO_ARGS="--mode hardware"` runs the paper's trigger; ARGS adds options to either.
DEMO_ARGS ?= --mode deadline
demo: setup
	$(VENV)/bin/evcatcher demo $(DEMO_ARGS) $(ARGS)

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy shared services evcatcher

test: lint browser
	$(VENV)/bin/pytest -q $(ARGS)

bench: setup
	for b in bench/bench_*.py; do $(PY) $$b || exit 1; done

# The shipped model (models/behi.*): data, sample sets, training, export. See models/README.md.
# Training and validation shots draw their sensor, look and camera per shot from [sensor_ranges]
# and fly with sidespin (+-25 deg), at 7-13 m/s and, in a second set, 13-20 m/s; negatives (no
# ball, noise, still, crossing, people) train the presence head. The test sets are the nominal
# sensor's 60 shots at 7-13 m/s (seed 3000, as model-nominal's) and 60 at 13-20 m/s. Five epochs
# on two threads, cosine schedule; the last ships (the lowest validation loss too;
# docs/reports/behi-train.log). About 30 min of data and 45-55 min of training on 2 cores.
# `make model MODEL_OUT=runs/model/out MODEL_REPORTS=runs/model/out` trains beside the shipped
# files instead of over them.
MODEL_DATA := runs/model
MODEL_OUT ?= models
MODEL_REPORTS ?= docs/reports
EVC := $(VENV)/bin/evcatcher
NET_FLAGS := --lr 3e-4 --batch 32 --seed 0 --variant light \
	--elapsed-input --coord-channels --ttc-from-impact --no-progress
SIDESPIN := --set launcher.spin_axis_tilt_min_deg=-25 --set launcher.spin_axis_tilt_max_deg=25
FAST := --set launcher.speed_min_mps=13 --set launcher.speed_max_mps=20
MODEL_TRAIN_FLAGS := --epochs 5 --threads 2 --lr-schedule cosine --presence-head \
	--thickness-augment 0.5 $(NET_FLAGS)
# Flags added to that recipe for an experiment beside it (a later flag wins), e.g. without
# the augmentation: `make -o model-data model MODEL_OUT=D MODEL_REPORTS=D
# MODEL_EXTRA="--thickness-augment 0"`.
MODEL_EXTRA ?=

.PHONY: model model-data
model-data: setup
	$(EVC) dataset generate $(MODEL_DATA)/train --shots 4800 --seed 1000 --force --jobs 2 $(SIDESPIN)
	$(EVC) dataset generate $(MODEL_DATA)/train-fast --shots 2400 --seed 1500 --force --jobs 2 \
		$(SIDESPIN) $(FAST)
	$(EVC) dataset generate $(MODEL_DATA)/val --shots 200 --seed 2000 --force --jobs 2 $(SIDESPIN)
	$(EVC) dataset generate $(MODEL_DATA)/val-fast --shots 100 --seed 2500 --force --jobs 2 \
		$(SIDESPIN) $(FAST)
	$(EVC) dataset generate $(MODEL_DATA)/test --shots 60 --seed 3000 --force --nominal-sensor
	$(EVC) dataset generate $(MODEL_DATA)/test-fast --shots 60 --seed 3500 --force --nominal-sensor \
		$(FAST)
	for split in train train-fast val val-fast; do \
		$(EVC) dataset samples $(MODEL_DATA)/$$split $(MODEL_DATA)/$$split.npz || exit 1; done
	# The test sets hold the whole flight (up to 60 BEHIs), so every streaming mode can commit.
	for split in test test-fast; do \
		$(EVC) dataset samples $(MODEL_DATA)/$$split $(MODEL_DATA)/$$split.npz --count 60 \
		|| exit 1; done
	$(EVC) dataset negatives $(MODEL_DATA)/neg-train.npz --windows 200 --seed 13000
	$(EVC) dataset negatives $(MODEL_DATA)/neg-val.npz --windows 40 --seed 14000
	$(EVC) dataset negatives $(MODEL_DATA)/neg-test.npz --windows 100 --seed 3 --nominal-sensor

model: model-data
	mkdir -p $(MODEL_OUT)
	$(EVC) train --samples $(MODEL_DATA)/train.npz --samples $(MODEL_DATA)/train-fast.npz \
		--samples $(MODEL_DATA)/neg-train.npz \
		--val $(MODEL_DATA)/val.npz --val $(MODEL_DATA)/val-fast.npz --val $(MODEL_DATA)/neg-val.npz \
		--out $(MODEL_OUT)/behi.pt $(MODEL_TRAIN_FLAGS) $(MODEL_EXTRA) | tee $(MODEL_REPORTS)/behi-train.log
	$(EVC) export $(MODEL_OUT)/behi.pt $(MODEL_OUT)/behi.onnx
	$(EVC) eval --model $(MODEL_OUT)/behi.pt --samples $(MODEL_DATA)/test.npz \
		--negatives $(MODEL_DATA)/neg-test.npz --out $(MODEL_REPORTS)/behi-eval.md
	$(EVC) eval --model $(MODEL_OUT)/behi.pt --samples $(MODEL_DATA)/test-fast.npz \
		--out $(MODEL_REPORTS)/behi-eval-fast.md

# The model of the simulator's nominal sensor (models/behi-nominal.*): 4,800 shots, every one
# with the nominal sensor and no sidespin, no negatives, no presence head; five epochs on one
# thread, the last ships. The most accurate where the events are the simulator's own.
NOMINAL_DATA := runs/nominal
.PHONY: model-nominal
model-nominal: setup
	$(EVC) dataset generate $(NOMINAL_DATA)/train --shots 4800 --seed 1000 --force --jobs 2 --nominal-sensor
	$(EVC) dataset generate $(NOMINAL_DATA)/val --shots 60 --seed 2000 --force --nominal-sensor
	$(EVC) dataset generate $(NOMINAL_DATA)/test --shots 60 --seed 3000 --force --nominal-sensor
	for split in train val; do \
		$(EVC) dataset samples $(NOMINAL_DATA)/$$split $(NOMINAL_DATA)/$$split.npz || exit 1; done
	$(EVC) dataset samples $(NOMINAL_DATA)/test $(NOMINAL_DATA)/test.npz --count 60
	$(EVC) train --samples $(NOMINAL_DATA)/train.npz --val $(NOMINAL_DATA)/val.npz \
		--out models/behi-nominal.pt --epochs 5 --threads 1 $(NET_FLAGS) \
		| tee docs/reports/behi-nominal-train.log
	$(EVC) export models/behi-nominal.pt models/behi-nominal.onnx
	$(EVC) eval --model models/behi-nominal.pt --samples $(NOMINAL_DATA)/test.npz \
		--out docs/reports/behi-nominal-eval.md
