# hdlr: the two commands are `make demo` and `make test`.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT ?= out/demo

.PHONY: install demo test lint bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	@# open3d needs libusb at import time.
	@if ! ldconfig -p | grep -q libusb-1.0.so.0; then \
		(apt-get update -qq && apt-get install -y -qq libusb-1.0-0) || \
		echo "warning: could not install libusb-1.0-0 (open3d needs it)"; fi
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

demo: install
	$(BIN)/hdlr run --out $(OUT)

test: install
	$(BIN)/ruff check hdlr tests benchmarks
	$(BIN)/python -m pytest -q tests --nbmake notebooks

lint: install
	$(BIN)/ruff check hdlr tests benchmarks

bench: install
	$(BIN)/python benchmarks/bench_control_loop.py
	$(BIN)/python benchmarks/bench_dataset.py
	$(BIN)/python benchmarks/bench_calibration.py

clean:
	rm -rf $(VENV) out
