# InterAgent Studio. `make studio` starts the studio; `make test` runs the whole test suite.
# Both create the virtual environment in .venv on first use.

PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
HOST ?= 127.0.0.1
PORT ?= 8080
MOTIONS := data/motions/v3/manifest.json

SYSTEM_PACKAGES := chromium libegl1 libgl1-mesa-dri
# Debian's packages: Chromium for the browser tests, Mesa's EGL for offscreen rendering
# (`interagent render`, the studio's Record). Installed when missing and apt-get can run.

.PHONY: studio test install motions system clean-venv

system:
	@missing=""; command -v chromium >/dev/null 2>&1 || missing="$$missing chromium"; \
	ldconfig -p 2>/dev/null | grep -q 'libEGL.so.1 ' || missing="$$missing libegl1 libgl1-mesa-dri"; \
	if [ -z "$$missing" ]; then exit 0; fi; \
	if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	  DEBIAN_FRONTEND=noninteractive apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(SYSTEM_PACKAGES) >/dev/null; \
	else echo "note: install$$missing (Debian: sudo apt-get install $(SYSTEM_PACKAGES)) for the browser tests and video rendering"; fi

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	# torch and torchvision first, as a matching pair (open-clip-torch needs torchvision).
	$(PY) -m pip install -q torch==2.14.1 torchvision==0.29.1
	$(PY) -m pip install -q -e '.[dev]'
	touch $@

install: $(VENV)/.installed

$(MOTIONS): $(VENV)/.installed
	$(PY) -m interagent motions build

motions: $(MOTIONS)

studio: $(VENV)/.installed $(MOTIONS) system
	$(PY) app.py --host $(HOST) --port $(PORT)

test: $(VENV)/.installed system
	$(PY) -m pytest -q

clean-venv:
	rm -rf $(VENV)
