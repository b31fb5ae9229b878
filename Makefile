# Needs only python3 (with its venv module); everything else goes into $(VENV).
VENV ?= .venv
PYTHON ?= python3
STAMP := $(VENV)/.installed
# the versions CI tested (pip constraints): a fresh clone installs those, not whatever is newest
CONSTRAINTS := constraints.txt

.PHONY: install test test-fast run proto constraints clean distclean

install: $(STAMP)

$(STAMP): pyproject.toml $(CONSTRAINTS)
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --upgrade pip
	$(VENV)/bin/python -m pip install -c $(CONSTRAINTS) -e '.[test]'
	# compile the simulator's kernels into numba's on-disk cache now, not on first use
	$(VENV)/bin/python -m rig.cli.warm
	touch $@

# refresh the pins on purpose: upgrade what pyproject.toml pulls in, test, then pin what is
# installed (tools/constraints.py: pyproject's requirements followed through their own)
constraints:
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --upgrade pip
	$(VENV)/bin/python -m pip install --upgrade -e '.[test]'
	$(VENV)/bin/python tools/constraints.py > $(CONSTRAINTS).new
	mv $(CONSTRAINTS).new $(CONSTRAINTS)
	touch $(STAMP)

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q

test-fast: $(STAMP)
	$(VENV)/bin/python -m pytest -q -m "not slow"

# the live rig on loopback (zenoh tcp/127.0.0.1:7447), the paper's 1000 → 7000 → 1000 rpm
# run in 2 min, recorded to run.mcap; Ctrl-C ends it early and the file is still complete
run: $(STAMP)
	$(VENV)/bin/rig run --record run.mcap $(RUN_ARGS)

# regenerate the protobuf module after editing rig/wire.proto (protoc from grpcio-tools)
proto: $(STAMP)
	$(VENV)/bin/python -m grpc_tools.protoc -I. --python_out=. rig/wire.proto

clean:
	rm -rf build .pytest_cache *.egg-info run.npz run.mcap
	find . -path ./$(VENV) -prune -o -type d -name __pycache__ -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV)
