# focalstack: every install step lives here. `make demo` runs the main job, `make test` the tests.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
SCENE  ?= disks
OUT    ?= out

.PHONY: setup demo test test-all bench render clean study ranging

setup: $(STAMP)

$(STAMP): pyproject.toml tools/ensure-llvm.sh
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	bash tools/ensure-llvm.sh $(PY)
	@touch $@

demo: $(STAMP)
	$(PY) -m recon design --near 0.3 --far 3 --focal-length 0.05 --planes 5 --plot $(OUT)/demo/placement.png

ranging: $(STAMP)
	$(PY) -m recon range ranging --out $(OUT)/ranging/ranging.json --plot $(OUT)/ranging/ranging.png

test: $(STAMP)
	$(PY) -m pytest -m "not slow" -q

test-all: $(STAMP)
	$(PY) -m pytest -q

render: $(STAMP)
	$(PY) -m recon render $(SCENE) --out $(OUT)/$(SCENE)

bench: $(STAMP)
	$(PY) bench/render.py --out $(OUT)/bench/render.json
	$(PY) bench/recon.py --out $(OUT)/bench/recon.json

clean:
	rm -rf $(OUT) .pytest_cache

# The five studies of issue 7 into $(OUT)/study/<name>/; finished points are reused (delete a folder to redo it).
STUDIES ?= speed-accuracy planes noise stability adaptive
study: $(STAMP)
	@for name in $(STUDIES); do $(PY) -m recon study $$name --out $(OUT)/study $(STUDY_FLAGS) || exit $$?; done
