# Everything a fresh machine needs: `make demo` and `make test` each create .venv,
# install the system libraries and the package, then run.
VENV   ?= .venv
PYTHON ?= python3
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.assetmap-installed
OUT    ?= demo_out

.PHONY: demo test lint bench install sysdeps clean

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

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks

bench: sysdeps $(STAMP)
	$(VENV)/bin/python benchmarks/speed.py
	$(VENV)/bin/python benchmarks/accuracy.py

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache
