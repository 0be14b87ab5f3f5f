# Everything a fresh machine needs: `make demo` and `make test` each create .venv,
# install the system libraries and the package, then run.
VENV   ?= .venv
PYTHON ?= python3
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.assetmap-installed
OUT    ?= demo_out
# The neural backends' own venv (docs/backends.md): torch, ultralytics, open_clip and
# sentence-transformers, several GB; `make test` and the core .venv never install them.
NEURAL_VENV  ?= .venv-neural
NEURAL_STAMP  = $(NEURAL_VENV)/.assetmap-installed

.PHONY: demo test test-neural lint bench install sysdeps clean

install: $(STAMP)

# open3d loads libusb-1.0 and libgomp at import time.
sysdeps:
	@if ! ldconfig -p | grep -q 'libusb-1.0.so.0' || ! ldconfig -p | grep -q 'libgomp.so.1'; then \
	  echo "Installing Debian packages libusb-1.0-0 libgomp1 (needed by open3d)"; \
	  if [ "$$(id -u)" = 0 ]; then SUDO=; else SUDO=sudo; fi; \
	  $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq libusb-1.0-0 libgomp1 \
	    || { echo "error: could not install libusb-1.0-0 and libgomp1; install them as root"; exit 1; }; \
	fi

$(STAMP): pyproject.toml | sysdeps
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[dev,scale]"
	@touch $(STAMP)

demo: sysdeps $(STAMP)
	$(VENV)/bin/assetmap demo --out $(OUT)

test: sysdeps $(STAMP)
	$(VENV)/bin/python -m pytest -q

$(NEURAL_STAMP): pyproject.toml | sysdeps
	@test -x $(NEURAL_VENV)/bin/python || $(PYTHON) -m venv $(NEURAL_VENV)
	$(NEURAL_VENV)/bin/python -m pip install -q --upgrade pip
	$(NEURAL_VENV)/bin/python -m pip install -q -e ".[dev,neural]"
	@touch $(NEURAL_STAMP)

# The adapters on small random models built offline, and MiniLM on its real weights.
test-neural: sysdeps $(NEURAL_STAMP)
	YOLO_CONFIG_DIR=$(CURDIR)/$(NEURAL_VENV)/ultralytics-settings \
	  $(NEURAL_VENV)/bin/python -m pytest -q tests/test_neural_*.py tests/test_retrieval.py

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks

bench: sysdeps $(STAMP)
	$(VENV)/bin/python benchmarks/speed.py
	$(VENV)/bin/python benchmarks/accuracy.py

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache
