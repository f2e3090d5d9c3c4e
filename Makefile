# AnkleCam: `make run` starts the app on the virtual lab, `make test` runs the whole suite headless.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# one pytest worker more than the cores: a part of the suite waits on the processes it starts (the CLI, killed
# commands, the virtual cameras), and a third worker fills those waits (3:48 against 3:59 on 2 cores)
TEST_WORKERS := $(shell $(PYTHON) -c "import os; print((os.cpu_count() or 1) + 1)")

.PHONY: run test test-fast demo bench screenshots clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet --no-compile -e '.[test]'
# pip byte-compiles on one core, compileall on every core (27 s against 37 s for the install here). PySide6's
# templates are not Python; any other file that fails is named, and only loses its cache, as under pip
	-$(BIN)/python -m compileall -q -j 0 -x '\.tmpl\.py$$' \
		"$$($(BIN)/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
	$(BIN)/python -c "from core.analysis.video_analysis import compile_kernels; compile_kernels()"  # numba's kernels into its cache, two at once
	$(BIN)/python -m compileall -q core app  # an editable install byte-compiles none of the project's modules
	touch $(STAMP)

# The app on the virtual lab (SIMULATED cameras). Linux needs Qt's xcb libraries: `anklecam gui` names them.
run: $(STAMP)
	$(BIN)/anklecam gui --simulate --study anklecam-study-simulated

demo: $(STAMP)
	$(BIN)/anklecam demo --out demo-output

# On every core and one more (pytest-xdist, each worker single-threaded so that they do not fight over the cores),
# then the tests marked `alone` (the GUI's, whose virtual cameras run in real time and yield the CPU to anything
# busy beside them) among themselves, as many at a time (they wait on their cameras: 57 s against 68 s two at a
# time), then the one that loads the machine itself, by itself. Each part keeps pytest's rewritten test modules in
# tests/__pycache__ for the next (this machine sets PYTHONDONTWRITEBYTECODE)
test: $(STAMP)
	PYTHONDONTWRITEBYTECODE= QT_QPA_PLATFORM=offscreen OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 \
		$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist worksteal -m "not alone"
	PYTHONDONTWRITEBYTECODE= QT_QPA_PLATFORM=offscreen $(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist worksteal \
		-m "alone and not loads_the_machine" tests/test_gui.py
	PYTHONDONTWRITEBYTECODE= QT_QPA_PLATFORM=offscreen \
		$(BIN)/python -m pytest -q -m "alone and loads_the_machine" tests/test_gui.py

# The inner loop (under 90 s on 2 cores): the suite without the tests marked slow (statistics loops, rendered
# trials, whole processes) or alone (the GUI's); make test runs them all
test-fast: $(STAMP)
	PYTHONDONTWRITEBYTECODE= QT_QPA_PLATFORM=offscreen OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 \
		$(BIN)/python -m pytest -q -n auto --dist worksteal -m "not slow and not alone"

# The GUI tests, writing their screenshots into docs/screenshots/ (a plain `make test` writes them to a temp folder)
screenshots: $(STAMP)
	ANKLECAM_SCREENSHOTS=$(CURDIR)/docs/screenshots QT_QPA_PLATFORM=offscreen $(BIN)/python -m pytest -q tests/test_gui.py

# Every benchmark, each one's output written, dated, to docs/benchmarks/<name>.txt (bench_clinician_waits.py
# writes its own file); a benchmark that fails leaves the file it would have replaced as it was, the others
# still run, and the failures are named at the end
bench: $(STAMP)
	failed=""; for f in benchmarks/bench_*.py; do \
		name=$$(basename $$f .py | sed 's/^bench_//; s/_/-/g'); out=docs/benchmarks/$$name.txt; \
		echo "== $$f"; \
		if [ "$$name" = clinician-waits ]; then $(BIN)/python $$f || failed="$$failed $$f"; continue; fi; \
		if { echo "# $$f, $$(date -u +%Y-%m-%dT%H:%MZ), $$(nproc) cores, load average $$(cut -d' ' -f1 /proc/loadavg)"; \
		     $(BIN)/python $$f 2>&1; } > $$out.part; then mv $$out.part $$out; cat $$out; \
		else cat $$out.part; rm -f $$out.part; failed="$$failed $$f"; fi; \
	done; \
	if [ -n "$$failed" ]; then echo "benchmarks that failed:$$failed"; exit 1; fi

clean:
	rm -rf $(VENV) build *.egg-info
