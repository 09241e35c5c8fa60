# The README's two commands: `make test` and `make benchmark`. Both create .venv when it is missing.
SHELL := /bin/bash
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
MVTB := machinevision-toolbox-python==2.4.1

.PHONY: test test-slow test-all benchmark benchmark-full benchmark-quick readme-tables speed speed-suite readme-speed tune-features lint docs venv clean

venv: $(STAMP)

# torch==2.13.0 comes first, from the CPU build: anything that pulls torch in later
# (stable-baselines3) then finds it satisfied instead of downloading a CUDA build. Where the CPU wheel
# comes from is pip's business: on this machine its configuration finds a local wheel; on a stock
# Linux box give PyTorch's CPU index, `make test TORCH_PIP_ARGS="--index-url https://download.pytorch.org/whl/cpu"`.
TORCH_PIP_ARGS ?=
$(STAMP): requirements.lock pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.13.0 $(TORCH_PIP_ARGS)
	$(PY) -m pip install --quiet -r requirements.lock
	$(PY) -m pip install --quiet --no-deps $(MVTB)
	$(PY) -m pip install --quiet --no-deps -e .
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -m "not slow" -q

test-slow: $(STAMP)
	$(PY) -m pytest -m slow -q

test-all: $(STAMP)
	$(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

# the documentation site (mkdocs.yml, docs/) into site/; --strict: a warning fails (tests/test_docs.py builds it too)
docs: $(STAMP)
	$(VENV)/bin/mkdocs build --strict

# the default suite (analytic, env, robustness: PointServo-v0's learned-vs-analytic question)
benchmark: $(STAMP)
	$(PY) agents/benchmark.py

# every part: the default suite, the assumption-breaking tiers, the MuJoCo arm envs, the other features' envs and
# vision-impedance control (the contact part)
benchmark-full: $(STAMP)
	$(PY) agents/benchmark.py --parts all

benchmark-quick: $(STAMP)
	$(PY) agents/benchmark.py --quick --out results-quick

# the full suite, its tables written into the README's and the docs pages' generated blocks
readme-tables: $(STAMP)
	$(PY) agents/benchmark.py --parts all --readme README.md

speed: $(STAMP)
	$(PY) benchmarks/speed.py
	$(PY) benchmarks/env_speed.py
	$(PY) benchmarks/keypoint_speed.py
	$(PY) benchmarks/impedance_speed.py

# the default suite's and --quick's wall times on a fresh clone of this commit (about four minutes)
speed-suite: $(STAMP)
	$(PY) benchmarks/suite_time.py

# the feature laws' tuned tables, one env after the other; each records the commit the recipe started
# at (the tables it has written by then do not make the tree dirty for the next)
FEATURE_ENVS = LineServo-v0 EllipseServo-v0 MomentServo-v0 PointServo-v0 StereoServo-v0 PhotometricServo-v0 KeypointServo-v0 KeypointServoImages-v0
tune-features: $(STAMP)
	c=$$(git describe --always --dirty --abbrev=12); \
	for e in $(FEATURE_ENVS); do \
	  IBVS_GYM_COMMIT=$$c $(PY) agents/tune_baselines.py --part features --env ibvs_gym/$$e || exit 1; \
	done

# every writer records the commit as it was before the first one edited README.md (and the docs pages);
# about half an hour: the test run, the three suites on a fresh clone, the speed tables
readme-speed: $(STAMP)
	c=$$(git describe --always --dirty --abbrev=12); \
	IBVS_GYM_COMMIT=$$c $(PY) benchmarks/test_time.py --readme README.md && \
	IBVS_GYM_COMMIT=$$c $(PY) benchmarks/suite_time.py --full --readme README.md && \
	IBVS_GYM_COMMIT=$$c $(PY) benchmarks/speed.py --readme README.md && \
	IBVS_GYM_COMMIT=$$c $(PY) benchmarks/env_speed.py --readme README.md

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .mypy_cache site
