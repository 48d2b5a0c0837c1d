# firesmoke: `make demo` runs the main job, `make test` runs the tests.
# Both install what they need into .venv/ on first use (Python 3.11, the bpy wheel).

PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-$(shell cksum < requirements.txt | cut -d' ' -f1)
NATIVE_SRC := $(wildcard native/src/*.c native/src/*.h native/include/*.h) native/setup.py native/pyproject.toml
NATIVE := $(VENV)/.native-built
SAMPLE := tests/data/fds/room_fire_small/room_fire_small.smv
OUT    := out

.PHONY: demo test bench bench-accuracy bench-cache bench-cache-references bench-scale clean native sanitize test-py313 venv313 pictures

$(STAMP): requirements.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --disable-pip-version-check -q -r requirements.txt
	rm -f $(VENV)/.installed-*
	touch $@

# The native core: one cp311-abi3 wheel in dist/, installed into the venv.
$(NATIVE): $(STAMP) $(NATIVE_SRC)
	rm -rf native/build dist/firesmoke_native-*.whl
	$(PY) -m pip wheel --disable-pip-version-check -q --no-deps --no-build-isolation -w dist ./native
	$(PY) -m pip install --disable-pip-version-check -q --no-deps --force-reinstall dist/firesmoke_native-*.whl
	touch $@

native: $(NATIVE)

# The main job: import the sample case, render it, print the times and the error; then
# the same frame in Blender (bpy) with FIRESMOKE's reference estimator and with Cycles
# from the same grids, both images and their difference written, times and RMS printed.
demo: $(STAMP) $(NATIVE)
	$(PY) -m firesmoke_addon.demo $(SAMPLE) --out $(OUT)
	$(PY) -m firesmoke_addon.render $(SAMPLE) --time 12 --out $(OUT)/room_fire_small_t12_blender.png \
	    --camera 1.5,3.0,0.35 --look-at 1.5,0.45,0.6 --width 100 --height 100 --set mode=reference --spp 64 \
	    --compare-cycles 64 --json $(OUT)/room_fire_small_t12_compare.json

test: $(STAMP) $(NATIVE)
	$(PY) -m pytest

# The same abi3 wheel under Python 3.13 with the bpy 5.3 wheel (Blender 5.1+, numpy 2): the
# native tests and the add-on tests.
PYTHON313 ?= $(firstword $(wildcard $(HOME)/.pyenv/versions/3.13*/bin/python3.13) python3.13)
VENV313 := .venv313
venv313: $(NATIVE)
	test -x $(VENV313)/bin/python || $(PYTHON313) -m venv $(VENV313)
	$(VENV313)/bin/python -m pip install --disable-pip-version-check -q "bpy==5.3.0" "numpy>=2" scipy pytest tqdm
	$(VENV313)/bin/python -m pip install --disable-pip-version-check -q --no-deps --force-reinstall dist/firesmoke_native-*.whl

test-py313: venv313
	$(VENV313)/bin/python -m pytest -q -p no:cacheprovider tests/test_native.py tests/test_surfaces.py tests/test_blender.py \
	    tests/test_blender_engine.py tests/test_blender_import.py tests/test_artist_path.py

# The native tests again on a build with AddressSanitizer and UndefinedBehaviorSanitizer
# (Python itself is not instrumented, so the runtimes are preloaded).
SAN := build/sanitize
sanitize: $(STAMP)
	rm -rf $(SAN) && mkdir -p $(SAN)/firesmoke_native
	cd native && FIRESMOKE_SANITIZE=1 ../$(PY) setup.py -q build_ext --build-lib ../$(SAN) --build-temp ../$(SAN)/tmp
	cp native/firesmoke_native/__init__.py $(SAN)/firesmoke_native/
	ASAN_OPTIONS=detect_leaks=0:abort_on_error=1 UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
	LD_PRELOAD="$$(gcc -print-file-name=libasan.so) $$(gcc -print-file-name=libubsan.so)" \
	PYTHONPATH=$(SAN) $(PY) -m pytest -q -p no:cacheprovider tests/test_native.py tests/test_marcher.py tests/test_surfaces.py \
	    tests/test_walker.py tests/test_blocks.py
	ASAN_OPTIONS=detect_leaks=0:abort_on_error=1 UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
	LD_PRELOAD="$$(gcc -print-file-name=libasan.so) $$(gcc -print-file-name=libubsan.so)" \
	PYTHONPATH=$(SAN) $(PY) -m pytest -q -p no:cacheprovider tests/test_cache.py -k "thread or cancel or lamp or world or wall or noise or grows or finer or infinite"

# All benchmarks (about 30 minutes on the 2-core machine, 23 of them the accuracy report):
# import, speed, accuracy against time, the effect planner (docs/speed.md, docs/accuracy.md,
# docs/planner.md, bench/results/).
# Cycles runs in the bpy 5.3 wheel when Python 3.13 is there (unbiased volumes, 6x faster),
# else in this venv's bpy 4.5.
bench: $(STAMP) $(NATIVE)
	-$(MAKE) venv313
	$(PY) bench/bench_import.py
	$(PY) bench/bench_speed.py
	$(PY) bench/bench_accuracy.py
	$(PY) bench/bench_cache.py
	$(PY) bench/bench_planner.py

# The accuracy report alone (docs/accuracy.md, bench/results/accuracy.json).
bench-accuracy: $(STAMP) $(NATIVE)
	-$(MAKE) venv313
	$(PY) bench/bench_accuracy.py

# Import and render time and memory at 10^6, 10^7 and 10^8 cells, and meshes far apart
# (docs/scale.md's grids section, bench/results/scale.json): about 5 minutes, 10 GB of memory
# and 5 GB of disk in /tmp at 10^8 cells (skipped when the memory is not there).
bench-scale: $(STAMP) $(NATIVE)
	$(PY) bench/bench_scale.py

# The pictures of docs/blender.md: each shipped case imported and rendered with F12's
# defaults in FIRESMOKE, Cycles and EEVEE, and FIRESMOKE's passes (docs/images/blender_*.png).
pictures: $(STAMP) $(NATIVE)
	$(PY) docs/make_pictures.py

clean:
	rm -rf $(OUT) .pytest_cache native/build dist $(NATIVE)

# The lighting cache's time against error on five views (room_fire_small from the demo's camera
# and inside the hot layer, room_fire at 5, 15 and 20 s from ../shared/fds_cases when it is
# there) beside the reference estimator, Mitsuba 3 and Cycles, and its build at 64k to 10M
# cells (docs/cache.md, bench/results/cache.json): about 20 minutes on the 2-core machine.
# It reads the saved references (bench/results/cache_reference_*.npz) and skips a view whose
# reference is missing or stale; `make bench-cache-references` renders those (hours for the
# view in the hot layer, resumable; never part of CI). QUICK=1: a two-minute check of the
# machinery that keeps nothing.
bench-cache: $(STAMP) $(NATIVE)
	-$(MAKE) venv313
	$(PY) bench/bench_cache.py $(if $(QUICK),--quick)

bench-cache-references: $(STAMP) $(NATIVE)
	$(PY) bench/bench_cache.py --references
