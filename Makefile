# focalstack: every install step lives here. `make demo` runs the main job, `make test` the tests.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
SCENE  ?= disks
OUT    ?= out

.PHONY: setup demo test test-slow test-all bench render clean study ranging validate

setup: $(STAMP)

# The core and both extras (render: Mitsuba/Dr.Jit/trimesh, studies: Dask), at the exact
# versions of constraints.txt; then a libLLVM that Dr.Jit can use and the browser of the viewer tests.
$(STAMP): pyproject.toml constraints.txt tools/ensure-llvm.sh tools/ensure-chromium.sh
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e '.[render,studies,test]'
	bash tools/ensure-llvm.sh $(PY)
	bash tools/ensure-chromium.sh
	@touch $@

# The main job: place the planes, render a reduced `disks` scene (151 x 151 px, 11 x 11 views),
# reconstruct it with five solvers at their data-chosen defaults (--truth only records the error per
# iteration), score them and write $(DEMO)/report.md with its figures: the trivial baseline
# (every view = S_ref / w_ref) as the first row, refocused images at the two disks' depths.
# Then the depth of the tv reconstruction and of the truth, scored against the ray-traced depth.
DEMO         := $(OUT)/demo
DEMO_RENDER  := --resolution 151 --views 11 --spp 32 --seed 0
DEMO_TRUTH   := $(DEMO)/render/lightfield.exr
DEMO_SOLVERS := tv prior direct fista gd
# The disks' distances [m], read from the scene (0.467 and 0.6481).
DEMO_DEPTHS   = $(shell $(PY) -c "from focalstack.scenes import load_scene; \
                  print(' '.join(str(d['distance']) for d in load_scene('disks').objects['disks']))")
demo: $(STAMP)
	$(PY) -m focalstack design --near 0.3 --far 3 --focal-length 0.05 --planes 5 --plot $(DEMO)/placement.png
	$(PY) -m focalstack render disks -o $(DEMO)/render $(DEMO_RENDER)
	for solver in $(DEMO_SOLVERS); do \
	    $(PY) -m focalstack recon $(DEMO)/render/stack.exr -o $(DEMO)/recon_$$solver.exr --solver $$solver \
	        --truth $(DEMO_TRUTH) || exit $$?; done
	$(PY) -m focalstack score $(DEMO)/recon_tv.exr --truth $(DEMO_TRUTH) --plot $(DEMO)/score_tv.png
	$(PY) -m focalstack compare $(foreach s,$(DEMO_SOLVERS),$(DEMO)/recon_$(s).exr) --truth $(DEMO_TRUTH) \
	    --stack $(DEMO)/render/stack.exr -o $(DEMO) --title "focalstack demo: the disks scene" \
	    $(foreach z,$(DEMO_DEPTHS),--refocus-depth $(z)) \
	    --figure "Detector placement (Fourier-slice rule, 0.3 m to 3 m)=$(DEMO)/placement.png" \
	    --figure "Rendered focal stack (previews)=$(DEMO)/render/stack_sheet.png" \
	    --figure "Rendered ground-truth light field (every view)=$(DEMO)/render/lightfield_sheet.png" \
	    --figure "Refocusing error of tv against depth, and its views' PSNR=$(DEMO)/score_tv.png"
	$(PY) -m focalstack view $(foreach s,$(DEMO_SOLVERS),$(DEMO)/recon_$(s).exr) --truth $(DEMO_TRUTH) \
	    --stack $(DEMO)/render/stack.exr -o $(DEMO)/viewer
	printf '\n[Interactive viewer of the five reconstructions](viewer/index.html) (open it in a browser; the switch picks one).\n' >> $(DEMO)/report.md
	$(PY) -m focalstack depth $(DEMO)/recon_tv.exr -o $(DEMO)/depth_tv --truth $(DEMO)/render/depth.exr
	$(PY) -m focalstack depth $(DEMO_TRUTH) -o $(DEMO)/depth_truth --truth $(DEMO)/render/depth.exr
	$(PY) -c "from focalstack.cli.depth import scores_markdown; print(scores_markdown([ \
	    ('tv reconstruction', '$(DEMO)/depth_tv_depth_scores.json'), \
	    ('ground-truth light field', '$(DEMO)/depth_truth_depth_scores.json')], figure='depth_tv_depth.png'), end='')" \
	    >> $(DEMO)/report.md
	@echo "demo report: $(DEMO)/report.md"
	@echo "demo viewer: $(DEMO)/viewer/index.html"

ranging: $(STAMP)
	$(PY) -m focalstack range ranging -o $(OUT)/ranging/ranging.json --plot $(OUT)/ranging/ranging.png

# Two tiers: `test` the fast tests (about 3-5 minutes on 2 cores), `test-slow` those marked slow
# (studies and long ray traces, each over a few seconds); `test-all` runs both in one session.
test: $(STAMP)
	$(PY) -m pytest -m "not slow" -q

test-slow: $(STAMP)
	$(PY) -m pytest -m slow -q

test-all: $(STAMP)
	$(PY) -m pytest -q

render: $(STAMP)
	$(PY) -m focalstack render $(SCENE) -o $(OUT)/$(SCENE)

# Ratios measured in one run: the renderer against Mitsuba's thinlens, the solvers at equal error, and the
# data-chosen parameters against the best of a sweep on the issue-18 panel (out/bench/panel.md: its table).
# sampling.py: Mitsuba's samplers, the truth's noise floor per second and whether the passes' spread predicts the error.
# design_gap.py: where the expected-error model misses the design study's optimum (issue 20).
bench: $(STAMP)
	$(PY) bench/render.py --out $(OUT)/bench/render.json
	$(PY) bench/recon.py --out $(OUT)/bench/recon.json
	$(PY) bench/panel.py --out $(OUT)/bench/panel.json --cache $(OUT)/bench/renders
	$(PY) bench/laplace_factor.py --out $(OUT)/bench/laplace_factor.json --cache $(OUT)/bench/renders
	$(PY) bench/panel.py --out $(OUT)/bench/panel_heldout.json --cache $(OUT)/bench/renders --solvers direct,layers,fista,cg \
	    --scenes disks-spread:48:5,disks-far:48:5,shelf:48:5,disks-spread:64:7,disks-far:64:7,shelf:64:7
	$(PY) bench/viewer.py --out $(OUT)/bench/viewer.json
	$(PY) bench/sampling.py --out $(OUT)/bench/sampling.json
	$(PY) bench/design_gap.py --out $(OUT)/bench/design_gap.json
	$(PY) bench/design_gradient.py --out $(OUT)/bench/design_gradient.json

clean:
	rm -rf $(OUT) .pytest_cache

# Issue 5: the analytic model against ray tracing, reports in $(OUT)/validate/<scene>/report.md.
# disks: 64 px, views 5-21, light field 64 spp, stacks 256 spp; room (path-traced RGB): 64 px, views 5-15,
# light field 32 spp, stacks 128 spp. Three renders per setting (the noise floor).
validate: $(STAMP)
	$(PY) -m focalstack validate disks -o $(OUT)/validate/disks --renders 3
	$(PY) -m focalstack validate room -o $(OUT)/validate/room --views 5,7,9,11,15 --spp 32 --renders 3

# The studies of issues 7 and 14 into $(OUT)/study/<name>/; finished points are reused (delete a folder to redo it).
# Then the planes study on the wide-range disks (0.3-3 m, 301 px), where the two placement rules differ by millimetres,
# each design scored against its own ray-traced truth (the resampled one is 0.0186 max RE off at N = 2 there).
STUDIES ?= speed-accuracy planes noise stability adaptive scaling design
study: $(STAMP)
	@for name in $(STUDIES); do $(PY) -m focalstack study $$name -o $(OUT)/study $(STUDY_FLAGS) || exit $$?; done
	$(PY) -m focalstack study planes --scene disks --own-truths -o $(OUT)/study-wide $(STUDY_FLAGS)
