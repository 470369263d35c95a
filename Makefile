# a2s: `make demo` and `make test` set everything up themselves (.venv, packages, libusb).
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
DEMO   ?= demo-output
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench clean-demo system-deps

# Open3D needs the system library libusb-1.0: install it when we can (root + apt), else say what to do.
system-deps:
	@if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "installing libusb-1.0-0 (needed by Open3D)"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null; \
	  else \
	    echo "error: Open3D needs the system library libusb-1.0. Install it, e.g. 'sudo apt-get install libusb-1.0-0'"; \
	    echo "       (Debian/Ubuntu), 'sudo dnf install libusbx' (Fedora) or 'brew install libusb' (macOS), then rerun."; \
	    exit 1; \
	  fi; \
	fi

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null || { echo "error: $(PYTHON) not found; a2s needs Python 3.11 (make PYTHON=/path/to/python3.11)"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	@touch $(STAMP)

# One process: the suite keeps both cores busy (its torch trainings and KISS-ICP run on 2 threads), so pytest-xdist
# with 2 workers was no faster (2026-12-24: 8 min 24 s against 8 min 41 s, 16 min of CPU; without
# OMP_WAIT_POLICY=PASSIVE the spinning threads of the two workers made it slower: half the tests in 11 min).
test: system-deps $(STAMP)
	$(BIN)/python -m pytest -q

# The lint rules are pyproject.toml's [tool.ruff] (120 columns; pycodestyle, pyflakes, import order).
lint: $(STAMP)
	$(BIN)/ruff check .

# Every stage built so far, on the synthetic home (no download, no GPU). Each step skips what is done.
demo: system-deps $(STAMP)
	$(BIN)/a2s-synth --preset demo --out $(DEMO)/captures
	$(BIN)/a2s-ingest $(DEMO)/captures/*/ --workspace $(DEMO)/workspace
	$(BIN)/a2s-register --workspace $(DEMO)/workspace
	$(BIN)/a2s-evaluate --workspace $(DEMO)/workspace --reference $(DEMO)/captures
	$(BIN)/a2s-view --workspace $(DEMO)/workspace --no-open
	$(BIN)/a2s-status --workspace $(DEMO)/workspace
	$(BIN)/a2s-behavior demo --world $(DEMO)/captures --out $(DEMO)/behavior
	@echo
	@echo "demo results:"
	@echo "  workspace (catalog, frames, registration, logs): $(DEMO)/workspace"
	@echo "  synthetic captures with their ground truth:       $(DEMO)/captures"
	@echo "  rerun recordings: $(DEMO)/workspace/recordings/registration.rrd and captures.rrd"
	@echo "  behaviour (model trained on the world's ground-truth motion, samples): $(DEMO)/behavior/behaviour.rrd"
	@echo "  open one with:    $(BIN)/a2s-view $(DEMO)/workspace/recordings/registration.rrd"

# The benchmarks that take minutes; the long ones (synthetic month, the big g2o graphs) are run by hand:
# `bench/bench_synth.py --only-month`, `bench/bench_graph.py` (see BENCHMARKS.md).
bench: system-deps $(STAMP)
	$(BIN)/python bench/bench_ingest.py
	$(BIN)/python bench/bench_synth.py --skip-month
	$(BIN)/python bench/bench_register.py
	$(BIN)/python bench/bench_loop_refinement.py --workspace bench/work/register-7scenes/ws --tag 7scenes
	$(BIN)/python bench/bench_register_record3d.py
	$(BIN)/python bench/bench_graph.py --graph parking-garage

clean-demo:
	rm -rf $(DEMO)
