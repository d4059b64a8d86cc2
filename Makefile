# One command sets up and runs the demo (make all), one sets up and runs the tests (make test).
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-$(shell cat pyproject.toml | cksum | cut -d' ' -f1)
CORES ?= 2
SNAKEMAKE := $(VENV)/bin/snakemake --workflow-profile workflow/profiles/default

.PHONY: all setup test test-fast bench lint dag clean

all: setup
	$(SNAKEMAKE) --cores $(CORES) all
	@echo "Done. Results: results/ (tables: results/evaluation/summary.md, figures: results/report/);"
	@echo "each job's log: logs/<rule>/; the HTML report: $(VENV)/bin/snakemake --report report.html"

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info[:2] == (3, 11) else "Python 3.11 is required (bpy 5.0.1); set PYTHON=python3.11")'
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev,eval]'
	rm -f $(VENV)/.installed-*
	touch $(STAMP)

setup: $(STAMP)

# two workers, one test file each at a time (module fixtures are built once per file)
test: setup
	$(PY) -m pytest -n $(CORES) --dist loadfile

# the edit loop: everything but the tests that run a Snakemake DAG (marked dag automatically)
# and those marked slow; docs/development.md says when to use which
test-fast: setup
	$(PY) -m pytest -n $(CORES) --dist loadfile -m "not dag and not slow"

bench: setup
	$(PY) tests/bench/bench_tension.py

lint: setup
	$(VENV)/bin/ruff check stages tests workflow/scripts
	$(VENV)/bin/ruff format --check stages tests workflow/scripts
	$(VENV)/bin/snakefmt --check Snakefile workflow/rules
	$(VENV)/bin/lint-imports --config pyproject.toml
	$(VENV)/bin/snakemake --lint

dag: setup
	$(VENV)/bin/snakemake --dag mermaid-js all

clean:
	rm -rf results logs benchmarks .snakemake
