# firesmoke: `make demo` runs the main job, `make test` runs the tests.
# Both install what they need into .venv/ on first use (Python 3.11, the bpy wheel).

PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-$(shell cksum < requirements.txt | cut -d' ' -f1)
SAMPLE := tests/data/fds/room_fire_small/room_fire_small.smv
OUT    := out

.PHONY: demo test bench clean

$(STAMP): requirements.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --disable-pip-version-check -q -r requirements.txt
	rm -f $(VENV)/.installed-*
	touch $@

demo: $(STAMP)
	$(PY) -m firesmoke_addon.fds info $(SAMPLE)
	$(PY) -m firesmoke_addon.fds export $(SAMPLE) --frames 0: --out $(OUT)/room_fire_small

test: $(STAMP)
	$(PY) -m pytest

bench: $(STAMP)
	$(PY) bench/bench_import.py

clean:
	rm -rf $(OUT) .pytest_cache
