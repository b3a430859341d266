# Two commands for a fresh machine:  make demo   and   make test
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo warmup test bench clean

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -c constraints.txt -e '.[all,test]'
	touch $(STAMP)

# warmup compiles the numba kernels of every command into the cache once (minutes on a
# fresh install, seconds after); the demo then loads them
demo: $(STAMP)
	$(VENV)/bin/lunarhda warmup
	$(VENV)/bin/lunarhda demo --out out/demo

# two test processes (one per core; each file's tests stay in one process, so that module
# fixtures are built once), then the tests that time a process, alone
test: $(STAMP)
	$(VENV)/bin/lunarhda warmup
	$(PY) -m pytest -q -n 2 --dist loadfile -m "not serial"
	$(PY) -m pytest -q -m serial -p no:cacheprovider
	NUMBA_DISABLE_JIT=1 $(PY) -m pytest -q -m kernels -p no:cacheprovider

bench: $(STAMP)
	$(PY) benchmarks/bench_pipeline.py
	$(PY) benchmarks/bench_montecarlo.py
	$(PY) -m pip install --quiet --disable-pip-version-check -c constraints.txt -e '.[bench]'
	$(PY) benchmarks/bench_fullres.py

warmup: $(STAMP)
	$(VENV)/bin/lunarhda warmup

clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis
