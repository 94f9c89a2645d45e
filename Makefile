# hdlr: the two commands are `make demo` and `make test`.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT ?= out/demo

.PHONY: install demo test lint bench clean

install: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	@# open3d needs libusb at import time.
	@if ! ldconfig -p | grep -q libusb-1.0.so.0; then \
		(apt-get update -qq && apt-get install -y -qq libusb-1.0-0) || \
		echo "warning: could not install libusb-1.0-0 (open3d needs it)"; fi
	@# Drake's RenderEngineGl (renderer: gl) needs an X server; hdlr starts Xvfb itself where DISPLAY is unset.
	@if ! command -v Xvfb >/dev/null 2>&1; then \
		(apt-get update -qq && apt-get install -y -qq xvfb) || \
		echo "warning: could not install xvfb (the GL renderer needs it; VTK, the default, does not)"; fi
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -c constraints.txt torch==2.13.0
	$(BIN)/pip install -q -c constraints.txt -e '.[dev]'
	touch $(STAMP)

demo: install
	$(BIN)/hdlr run --out $(OUT)

test: install
	$(BIN)/ruff check hdlr tests benchmarks
	$(BIN)/python -m pytest -q -n 2 notebooks tests --nbmake --nbmake-timeout=900

lint: install
	$(BIN)/ruff check hdlr tests benchmarks

bench: install
	$(BIN)/python benchmarks/bench_control_loop.py
	$(BIN)/python benchmarks/bench_dataset.py
	$(BIN)/python benchmarks/bench_calibration.py

clean:
	rm -rf $(VENV) out
