# The two set-up commands of the README:
#   make demo   install (first time) and run the main job
#   make test   install (first time) and run the tests
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl

.PHONY: demo test test-slow lint install system-deps clean

install: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	@$(MAKE) --no-print-directory system-deps
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -c constraints.txt -e ".[dev]"
	touch $(STAMP)

# Offscreen rendering needs libEGL and Mesa; install them where they are missing (Debian).
system-deps:
	@if ! ldconfig -p | grep -q libEGL.so.1; then \
	  if command -v apt-get >/dev/null && [ "$$(id -u)" = 0 ]; then \
	    apt-get update -qq && apt-get install -y -qq libegl1 libgl1-mesa-dri libglx-mesa0 >/dev/null; \
	  else echo "warning: libEGL not found; video rendering needs libegl1 and Mesa"; fi; \
	fi

demo: $(STAMP)
	$(VENV)/bin/clapmpc demo --out runs/demo

test: $(STAMP)
	$(PY) -m pytest -m "not slow" -q

test-slow: $(STAMP)
	$(PY) -m pytest -m slow -q

lint: $(STAMP)
	$(VENV)/bin/ruff check clapmpc tests
	$(VENV)/bin/ruff format --check clapmpc tests
	$(VENV)/bin/mypy

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache
