# railgrip — every target creates .venv on first use and installs what it needs.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
OUT     ?= out

.PHONY: test demo check bench fmt lint clean recordings browser

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip >/dev/null
	$(BIN)/pip install -e '.[dev]'
	touch $(STAMP)

# Debian's chromium for the browser test (tests/e2e/test_web.py, driven by Playwright): installed
# where /usr/bin/chromium is missing, apt-get exists and we are root; elsewhere, or when the
# install fails, that test is skipped and says why.
browser:
	@if [ ! -x /usr/bin/chromium ] && command -v apt-get >/dev/null 2>&1 && [ "$$(id -u)" = 0 ]; then \
		echo "installing Debian's chromium for the browser test"; \
		(apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium) \
			|| echo "could not install chromium: the browser test will be skipped"; \
	fi

test: $(STAMP) browser
	$(BIN)/pytest -q

demo: $(STAMP)
	$(BIN)/railgrip demo --out $(OUT)/demo

check: $(STAMP) browser
	$(BIN)/ruff format --check .
	$(BIN)/ruff check .
	$(BIN)/python tools/check_history.py
	$(BIN)/pytest -q

fmt: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: $(STAMP)
	$(BIN)/python -m bench.run --out bench/results.json

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .ruff_cache

# The small reference recordings shipped in recordings/ (see recordings/README.md).
recordings: $(STAMP)
	$(BIN)/railgrip simulate --level dry  --scale full --duration 30 --noise 1e-5 --train ref-dry  --route ref --out recordings/dry_full.mcap
	$(BIN)/railgrip simulate --level vlow --scale full --duration 30 --noise 1e-5 --train ref-vlow --route ref --out recordings/vlow_full.mcap
	$(BIN)/railgrip simulate --step dry:vlow@15 --scale full --duration 30 --noise 1e-5 --odometry-offset 5 --odometry-scale 0.005 --train ref-step --route ref --out recordings/step_full.mcap

# The patch-free soak of bench/fleet/soak.json: false alarms per 1000 train-km over at least
# 2000 train-km of generated scenarios, offline, on both cores (bench/fleet/README.md).
.PHONY: soak
soak: $(STAMP)
	$(BIN)/railgrip fleet soak --train-km 2000 --seed 1 --jobs 2 --out bench/fleet

# The fault and hostile-input soak of bench/faults/soak.json (bench/soak_faults.py): the kill -9
# cycle of tests/e2e/test_faults.py and the attacks of tests/e2e/test_hostile.py for
# SOAK_MINUTES over real processes on loopback, with RSS and rejection counts; not in `make test`.
SOAK_MINUTES ?= 10
.PHONY: soak-faults
soak-faults: $(STAMP)
	$(BIN)/python -m bench.soak_faults --minutes $(SOAK_MINUTES) --out bench/faults/soak.json
