# Two entry points for a fresh machine: `make demo` and `make test`. Both create .venv.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
OUT ?= out/demo
STAMP := $(VENV)/.installed

.PHONY: demo test build venv bench clean

$(STAMP): pyproject.toml CMakeLists.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q "scikit-build-core>=0.10" "pybind11>=2.12"
	# torch==2.13.0 is the CPU build that lies on this machine's disk (train extra only).
	$(PIP) install -q --no-build-isolation -e ".[test,train,viz]"
	# Ouster pcaps and packet bags: ouster-sdk pins rosbags==0.9.23, so without its own dependencies.
	$(PIP) install -q --no-deps "ouster-sdk>=1.0,<2"
	touch $(STAMP)

venv: $(STAMP)

# Rebuild the C++ core after editing cpp/ (serialised: helpers share one build folder).
build: $(STAMP)
	flock /tmp/msotq-build.lock $(PIP) install -q --no-build-isolation --no-deps -e .

demo: build
	$(VENV)/bin/msotq demo --out $(OUT)

test: build
	$(PY) -m pytest -q

# The benchmarks that need no recorded data, one after another (each prints its table and
# writes bench/results/NAME.json); the others take recordings: docs/benchmarks.md says how.
BENCHES ?= ikd_scaling mpc planner occupancy_range sim_rates detector locomotion stack_parts map_deskew
bench: build
	for b in $(BENCHES); do OMP_NUM_THREADS=1 $(PY) -m bench.$$b || exit $$?; done

clean:
	rm -rf build $(VENV) out
