# The two commands of the quick start: `make demo` and `make test`. Both set everything up first.
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
LLVM_STAMP := $(VENV)/.llvm

.PHONY: setup demo test test-slow lint bench clean

setup: $(STAMP) $(LLVM_STAMP)

$(VENV)/bin/python:
	python3 -m venv $(VENV)

$(STAMP): pyproject.toml | $(VENV)/bin/python
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $@

# Debian's libllvm19 lets Mitsuba's llvm_ad_rgb variant run; the preinstalled LLVM 14/15 abort.
$(LLVM_STAMP): | $(VENV)/bin/python
	@bash .ci/install-llvm.sh
	touch $@

demo: setup
	$(VENV)/bin/simgi doctor
	$(VENV)/bin/simgi render scenes/stomach.toml -o demo/naneye --frames 12 --force
	$(VENV)/bin/simgi verify demo/naneye
	$(VENV)/bin/simgi sheet demo/naneye -o demo/sheet.png
	$(VENV)/bin/simgi preview demo/naneye -o demo/preview.png
	$(VENV)/bin/recon validate --quick -o demo/report --cache demo/cache
	@echo "demo written to demo/: naneye/ (dataset), sheet.png, preview.png, report/report.md"

# A test that hangs fails after 15 minutes with its stack (pytest-timeout) instead of taking CI's whole limit.
test: setup
	$(PY) -m pytest -q --timeout 900

test-slow: setup
	$(PY) -m pytest -q -m slow

lint: setup
	$(VENV)/bin/ruff check .

bench: setup
	$(PY) bench/run.py

clean:
	rm -rf demo .pytest_cache
