# The two commands of the README:
#   make serve   start the planning service with the shipped model
#   make test    run every test (Rust unit, integration and doc tests; Python pipeline tests)
#
# And `make lint-python`: ruff (lint only, ruff.toml) on every Python file of the repository;
# `make lint-rust`: clippy with warnings as errors on every crate and target, and the house rules
# (scripts/house_rules.py: file and function sizes, no import circle between a crate's files).
#
# Both install what they need themselves: a Python virtual environment (.venv) with the pipeline's
# requirements, which also provides the ONNX Runtime shared library (PyPI wheel onnxruntime==1.31.1)
# that the `ort` crate loads at run time (load-dynamic: nothing is downloaded at build time).

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
REQ    := models/train/requirements.txt
LOCK   := models/train/requirements.lock
STAMP  := $(VENV)/.installed
# No pip cache: a fresh CI machine's disk would otherwise hold every wheel twice (~3 GB more).
PIP    := $(PY) -m pip install --quiet --no-cache-dir --disable-pip-version-check

.PHONY: test test-rust test-python serve venv bench fmt lint-python lint-python-deps lint-rust report scene-report lock docs docs-deps examples

# The pinned closure of requirements.txt (requirements.lock), without resolving again: --no-deps lets
# it leave out triton, which torch pulls in on Linux but only torch.compile on a GPU uses.
$(STAMP): $(LOCK)
	$(PYTHON) -m venv $(VENV)
	$(PIP) --no-deps -r $(LOCK)
	touch $(STAMP)

# Regenerate requirements.lock after editing requirements.txt (asks PyPI's resolver; installs nothing).
lock: venv
	$(PY) -m pip install --quiet --dry-run --ignore-installed --report $(VENV)/lock.json -r $(REQ)
	$(PY) scripts/write_lock.py $(VENV)/lock.json $(LOCK) --drop triton

venv: $(STAMP)

# ONNX Runtime from the wheel in the venv.
ORT_LIB = $(shell $(PY) -c "import onnxruntime, glob, os; print(sorted(glob.glob(os.path.join(os.path.dirname(onnxruntime.__file__), 'capi', 'libonnxruntime.so*')))[-1])" 2>/dev/null)

# Container tree, Python client, deployment manifests (make runtime-tree / serve-tree / test-ship).
include deploy/ship.mk
# The container image, built and run for real (make image / test-image / image-clean).
include deploy/image.mk

# The tests build the release profile: the runtime tree, `make serve` and the README-commands check use
# that same build, so a clean clone compiles the dependencies and the crate once, not twice (CI on this
# 2-core machine: ~8 min for each build of everything).
test: venv
	ORT_DYLIB_PATH="$(ORT_LIB)" cargo test --workspace --release --locked
	cd models/train && ../../$(PY) -m pytest tests
	cd eval && ../$(PY) -m pytest tests

test-rust:
	ORT_DYLIB_PATH="$(ORT_LIB)" cargo test --workspace --release --locked

test-python: venv
	cd models/train && ../../$(PY) -m pytest tests
	cd eval && ../$(PY) -m pytest tests

# The evaluation report from `deft eval` results: make report RESULTS=runs/quick.jsonl OUT=out/report
# With VIEWS=DIR (e.g. VIEWS=out/report/views): `deft eval views` first writes 3D views of failing
# trials of VIEWS_PLANNERS (planned again from their seeds, checked against their lines) into DIR, and
# report.md links them from each row. Exit 1 of `deft eval views` (a trial did not reproduce) goes on:
# the report counts those trials.
VIEWS_PLANNERS ?= deft_service,deft
report: venv
ifdef VIEWS
	ORT_DYLIB_PATH="$(ORT_LIB)" cargo run --release --locked --quiet -- eval views --results $(RESULTS) \
		--out $(VIEWS) --planners $(VIEWS_PLANNERS) || test $$? -eq 1
	cd eval && ../$(PY) -m deft_report --results ../$(RESULTS) --out ../$(OUT) --paper-table --views ../$(VIEWS)
else
	cd eval && ../$(PY) -m deft_report --results ../$(RESULTS) --out ../$(OUT) --paper-table
endif

# The scene benchmark's report from `deft eval scenes` results: make scene-report RESULTS=runs/scenes-s1.jsonl OUT=out/scenes
scene-report: venv
	cd eval && ../$(PY) -m deft_report.scenes --results ../$(RESULTS) --out ../$(OUT)

# The examples/ against a real server (the shipped model): the Rust client, the Python client and a
# sequence in a stored scene. `cargo test` already built the examples; the Python ones need the
# installed client (`make ship-venv`).
examples: venv ship-venv
	cargo build --release --locked --bin deft --examples
	ORT_DYLIB_PATH="$(ORT_LIB)" PYTHON=$(PY) scripts/run_examples.sh

serve: venv
	ORT_DYLIB_PATH="$(ORT_LIB)" cargo run --release --locked -- serve

bench: venv
	ORT_DYLIB_PATH="$(ORT_LIB)" cargo bench --locked --features bench

fmt:
	cargo fmt --all

# ruff, pinned, in the same venv. It needs none of the pipeline's requirements, so a clean clone's first
# stage creates the bare venv (if there is none yet) and installs ruff alone: a few seconds, not the
# venv's minutes; `make venv` later fills the same venv.
RUFF_VERSION := 0.17.5
RUFF_STAMP   := $(VENV)/.ruff-$(RUFF_VERSION)

$(RUFF_STAMP):
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) ruff==$(RUFF_VERSION)
	touch $@

lint-python-deps: $(RUFF_STAMP)

lint-python: $(RUFF_STAMP)
	$(VENV)/bin/ruff check .

# clippy in the release profile: its dependency metadata is built once per clean clone (~1.5 min here).
# CI lints the same targets without this second pass: clippy-driver compiles our crates in its builds (.ci/run).
lint-rust:
	cargo clippy --workspace --all-targets --features deft/bench --release --locked -- -D warnings
	python3 scripts/house_rules.py

# The docs book (docs/, mkdocs.yml) into target/docs-site/: MkDocs from PyPI, its closure pinned in
# docs/requirements.txt and installed with --no-deps into the project's .venv (created bare here when
# missing: `make test` fills it later; the shared pins are the lock's). --strict: a broken link or anchor,
# or a page left out of the nav, fails.
DOCS_REQ   := docs/requirements.txt
DOCS_STAMP := $(VENV)/.docs-installed

$(DOCS_STAMP): $(DOCS_REQ)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) --no-deps -r $(DOCS_REQ)
	touch $@

docs-deps: $(DOCS_STAMP)

docs: $(DOCS_STAMP)
	$(VENV)/bin/mkdocs build --strict --config-file mkdocs.yml --site-dir target/docs-site
