# Two entry points, both doing the whole set-up from python3 + pip (README).
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: run test bench clean

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/lab run protocols/exp2.yaml

test: $(STAMP)
	@# the report's page test renders it in headless Chromium (Debian package; root installs it)
	@command -v chromium >/dev/null || { [ "$$(id -u)" = 0 ] && apt-get update -q && \
	  apt-get install -y -q chromium; } || echo "chromium not installed (needs root and apt):" \
	  "the report's browser test will be skipped"
	$(PY) -m pytest -q --durations=30

bench: $(STAMP)
	$(PY) bench/bench_planner.py

clean:
	rm -rf $(VENV) data/runs data/plans .cache
