# AnkleCam: `make run` starts the app on the virtual lab, `make test` runs the whole suite headless.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test demo bench screenshots clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	$(BIN)/python -c "from core.analysis.video_analysis import warm_up; warm_up()"  # compile the numba kernels once, into numba's cache
	$(BIN)/python -m compileall -q core app  # an editable install byte-compiles none of the project's modules
	touch $(STAMP)

# The app on the virtual lab (SIMULATED cameras). Linux needs Qt's xcb libraries: `anklecam gui` names them.
run: $(STAMP)
	$(BIN)/anklecam gui --simulate --study anklecam-study-simulated

demo: $(STAMP)
	$(BIN)/anklecam demo --out demo-output

# On every core (pytest-xdist, each worker single-threaded so that the workers do not fight over the cores),
# then the tests marked `alone` (the GUI's: its virtual cameras yield the CPU to anything busy beside them)
test: $(STAMP)
	QT_QPA_PLATFORM=offscreen OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 \
		$(BIN)/python -m pytest -q -n auto --dist worksteal -m "not alone"
	QT_QPA_PLATFORM=offscreen $(BIN)/python -m pytest -q -m alone tests/test_gui.py

# The GUI tests, writing their screenshots into docs/screenshots/ (a plain `make test` writes them to a temp folder)
screenshots: $(STAMP)
	ANKLECAM_SCREENSHOTS=$(CURDIR)/docs/screenshots QT_QPA_PLATFORM=offscreen $(BIN)/python -m pytest -q tests/test_gui.py

bench: $(STAMP)
	for f in benchmarks/bench_*.py; do $(BIN)/python $$f || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info
