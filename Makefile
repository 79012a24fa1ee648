# The two set-up commands of the README. Each creates its own virtual environment.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= results/run

.PHONY: run test bench results clean

$(BIN)/activate:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# Installs graphpose with every backend and runs the main job: the paper's comparison on a freshly
# simulated small study (2 subjects x 4 tasks, clear and occluded, from a fixed seed), every
# backend in every sensor mode, with the report; the same, fused, on the bundled real motion
# capture replayed through the camera and the stylus; plus the body model's figures.
run: $(BIN)/activate
	$(BIN)/python -m pip install --quiet -e ".[all]"
	rm -rf $(OUT)
	$(BIN)/graphpose demo --out $(OUT)/demo
	$(BIN)/graphpose simulate-study $(OUT)/study --subjects 2 --duration 4 --seed 1
	$(BIN)/graphpose compare $(OUT)/study --backends pf,pf-paper,smoother,nlp --out $(OUT)/compare
	$(BIN)/graphpose simulate-study $(OUT)/real-motion --bundled-motion --seed 1
	$(BIN)/graphpose compare $(OUT)/real-motion --backends pf,smoother,fixed-lag,nlp --sensors fused --burn-in 0 --out $(OUT)/compare-real-motion

# Installs graphpose with every backend and the test tools; lints (ruff), type-checks (pyright,
# basic, against this environment's packages, with its own Node from PyPI) and runs the whole
# test suite.
test: $(BIN)/activate
	$(BIN)/python -m pip install --quiet -e ".[all,test]"
	$(BIN)/ruff check .
	$(BIN)/pyright --pythonpath $(BIN)/python
	$(BIN)/python -m pytest

bench: $(BIN)/activate
	$(BIN)/python -m pip install --quiet -e ".[all]"
	for script in bench/bench_*.py; do echo "== $$script"; $(BIN)/python $$script || exit 1; done

# Installs graphpose with every backend and regenerates docs/results.md: the bench scripts' tables,
# each with its date, machine and command (RESULTS_FLAGS=--quick: small sizes).
RESULTS_FLAGS ?=
results: $(BIN)/activate
	$(BIN)/python -m pip install --quiet -e ".[all]"
	$(BIN)/python bench/results.py $(RESULTS_FLAGS)

clean:
	rm -rf $(VENV) results build *.egg-info
