# Two commands for a fresh machine:  make demo   and   make test
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test bench clean

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -c constraints.txt -e '.[all,test]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/lunarhda demo --out out/demo

# two test processes (one per core; each file's tests stay in one process, so that module
# fixtures are built once), then the tests that time a process, alone
test: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadfile -m "not serial"
	$(PY) -m pytest -q -m serial -p no:cacheprovider
	NUMBA_DISABLE_JIT=1 $(PY) -m pytest -q -m kernels -p no:cacheprovider

bench: $(STAMP)
	$(PY) benchmarks/bench_pipeline.py
	$(PY) benchmarks/bench_montecarlo.py
	$(PY) -m pip install --quiet --disable-pip-version-check -c constraints.txt -e '.[bench]'
	$(PY) benchmarks/bench_fullres.py

clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis
