# InterAgent Studio. `make studio` starts the studio; `make test` runs the whole test suite.
# Both create the virtual environment in .venv on first use.

PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
HOST ?= 127.0.0.1
PORT ?= 8080
MOTIONS := data/motions/v3/manifest.json

.PHONY: studio test install motions clean-venv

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

studio: $(VENV)/.installed $(MOTIONS)
	$(PY) app.py --host $(HOST) --port $(PORT)

test: $(VENV)/.installed
	$(PY) -m pytest -q

clean-venv:
	rm -rf $(VENV)
