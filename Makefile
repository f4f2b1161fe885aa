# Set-up, demo and test entry points of ofc (see README.md).
# Everything runs from the project's own virtual environment in .venv; nothing is installed
# into the system Python.

PYTHON ?= python3.11
VENV := .venv
VPY := $(VENV)/bin/python
PIP := $(VPY) -m pip --disable-pip-version-check --require-virtualenv --timeout 60 --retries 5
STAMP := $(VENV)/.stamp
TEST_TIMEOUT ?= 600
# Test files run on this many pytest-xdist workers at once, each file whole in one worker (its
# module fixtures run once) and each worker in its own part of OFC_DOMAIN_ID_RANGE
# (test/conftest.py). 0, the default, runs the tests one after another. TEST_JOBS=2 takes
# about 60 % of the time on two cores, but beside two busy loops it starved real-time
# loop tests in two runs of five (a restarted node 8 s to start, a goal 1 cm short after a
# 250 ms stall), where one after another they passed (README.md gives both times).
TEST_JOBS ?= 0

.PHONY: venv demo test clean distclean

venv: $(STAMP)

# Rebuilt only when one of its inputs changes, so a second `make venv` does nothing.
# The editable install uses --use-pep517: a legacy `setup.py develop` would put the console
# scripts in $(VENV)/lib/ofc (setup.cfg's colcon layout) instead of $(VENV)/bin.
$(STAMP): requirements.txt setup.py setup.cfg package.xml
	test -x $(VPY) || $(PYTHON) -m venv $(VENV)
	$(VPY) -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' \
		|| { echo '$(VENV) is not Python 3.11: run make distclean and retry' >&2; exit 1; }
	$(PIP) install -r requirements.txt
	$(PIP) install --no-deps --no-build-isolation --use-pep517 -e .
	touch $@

# The main job: both simulations of Section V through the four-node ROS 2 loop in lockstep
# (each compared with the library's sampled run), then the library's continuous runs.
demo: venv
	$(VENV)/bin/ofc-loop --scenario paper-1 --out results/paper-1/loop
	$(VENV)/bin/ofc-loop --scenario paper-2 --out results/paper-2/loop
	$(VENV)/bin/ofc-sim --scenario paper-1 --out results/paper-1/continuous
	$(VENV)/bin/ofc-sim --scenario paper-2 --out results/paper-2/continuous
	@echo 'Results: results/paper-1 and results/paper-2 (loop/: ROS 2 loop and bag;' \
		'continuous/: library). Compare loop/summary.json "versus_library_sampled".'

test: venv
	$(VPY) -m pytest -q test -n $(TEST_JOBS) --dist loadfile --timeout=$(TEST_TIMEOUT) \
		--durations=15

clean:
	rm -rf results build install log .pytest_cache *.egg-info
	find . -path ./$(VENV) -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV)
