# Two commands: `make run` (set up, then run the main job) and `make test` (set up, then run the tests).
PYTHON ?= python3
VENV ?= .venv
# On a Pi with Debian's python3-picamera2, the venv must see system packages to use the Pi camera.
VENV_FLAGS ?= $(shell [ -d /usr/lib/python3/dist-packages/picamera2 ] && echo --system-site-packages)
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test bench lint clean

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(sys.version_info < (3, 11))' || \
		{ echo "posedetector needs Python >= 3.11 (found: $$($(PYTHON) --version 2>&1))"; exit 1; }
	@[ -x $(BIN)/python ] || $(PYTHON) -m venv $(VENV_FLAGS) $(VENV) || \
		{ rm -rf $(VENV); echo "could not create a virtualenv: on Debian / Raspberry Pi OS run 'sudo apt install python3-venv'"; exit 1; }
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	@touch $(STAMP)

run: $(STAMP)
	$(BIN)/posedetector demo

test: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/posedetector bench

clean:
	rm -rf $(VENV) build src/*.egg-info .pytest_cache .ruff_cache
