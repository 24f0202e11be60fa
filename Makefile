# minisim — make run · make test · make bench
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip
STAMP_RUN  := $(VENV)/.installed-run
STAMP_DEV  := $(VENV)/.installed-dev

WEB        := services/audio_visual/web
WEB_STAMP  := $(WEB)/dist/.built

.PHONY: run test bench soak lint typecheck pytest clean web chromium

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip

$(STAMP_RUN): pyproject.toml | $(PY)
	$(PIP) install --quiet -e .
	touch $@

$(STAMP_DEV): pyproject.toml | $(PY)
	$(PIP) install --quiet -e ".[dev]"
	touch $@ $(STAMP_RUN)

## make web: the page of minisim-av (three.js from npm, bundled by esbuild); without npm, one line says what to install
web: $(WEB_STAMP)

$(WEB_STAMP): $(WEB)/package.json $(WEB)/package-lock.json $(WEB)/index.html $(wildcard $(WEB)/src/*.js)
	@if command -v npm >/dev/null 2>&1; then \
		cd $(WEB) && npm ci --no-audit --no-fund --loglevel=error && npm run --silent build && touch dist/.built; \
	else echo "make web: node and npm are missing, the web page is not built: apt-get install nodejs npm"; fi

## chromium: Debian's headless Chromium for the page's tests (installed when missing and we are root with apt-get)
chromium:
	@command -v chromium >/dev/null 2>&1 || { if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; \
	else echo "chromium is missing (the page's tests need it): apt-get install chromium"; fi; }

## make run: install into .venv and drive the default scenario end to end (minisim up with its defaults)
run: $(STAMP_RUN) web
	$(PY) -m services.common.jit
	$(VENV)/bin/minisim up

## make test: install with dev extras, then ruff, mypy and pytest
test: $(STAMP_DEV) web chromium lint typecheck pytest

lint: $(STAMP_DEV)
	$(VENV)/bin/ruff check .

typecheck: $(STAMP_DEV)
	$(VENV)/bin/mypy

pytest: $(STAMP_DEV)
	$(VENV)/bin/pytest

## make bench: figures printed as a table (never asserted by tests)
bench: $(STAMP_DEV)
	$(PY) -m benchmarks

## make soak [DURATION=S] [SOAK_ARGS="--scenario … --out DIR"]: minisim up for 30 min; memory growth, loop jitter,
## messages lost at the recorder, restarts, the gateway's modes (soak.json, soak.png in the run folder; not in test/bench)
DURATION  ?= 1800
SOAK_ARGS ?=
soak: $(STAMP_RUN) web
	$(PY) -m benchmarks.soak --duration $(DURATION) $(SOAK_ARGS)

clean:
	rm -rf $(VENV) .mypy_cache .ruff_cache .pytest_cache .hypothesis
