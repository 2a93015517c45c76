# animz: `make demo` and `make test` do everything on a fresh machine.
SHELL  := /bin/bash
VENV   := .venv
PY     := $(VENV)/bin/python
ANIMZ  := $(VENV)/bin/animz
DEMO   := out/demo
SAMPLE := samples/walker.usdc

native:
	bash scripts/build_native.sh

.PHONY: native install demo test test-fast sample clean paper bench fuzz archive verify

install: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml requirements.lock scripts/install.sh stages/native.c stages/native.h scripts/build_native.sh
	bash scripts/install.sh

demo: install
	@mkdir -p $(DEMO)
	$(ANIMZ) encode $(SAMPLE) -o $(DEMO)/walker.animz --relative-tolerance 1e-3
	$(ANIMZ) info $(DEMO)/walker.animz
	$(ANIMZ) frame $(DEMO)/walker.animz 40 --track /World/Character/Body -o $(DEMO)/body-frame40.ply
	$(ANIMZ) decode $(DEMO)/walker.animz -o $(DEMO)/walker-decoded.usdc
	$(PY) scripts/demo_check.py $(SAMPLE) $(DEMO)/walker.animz $(DEMO)/walker-decoded.usdc

test: install
	$(VENV)/bin/pytest -q

test-fast: install
	$(VENV)/bin/pytest -q -m "not slow"

sample: install
	$(PY) scripts/make_sample.py $(SAMPLE)

clean:
	rm -rf out .pytest_cache .hypothesis

paper: install
	$(ANIMZ) paper -o out/paper

bench: install
	$(ANIMZ) bench -o bench/results

FUZZ_SECONDS ?= 120
fuzz: install
	$(VENV)/bin/pip install -q atheris
	mkdir -p out && cd out && ../$(PY) ../scripts/fuzz_container.py $(FUZZ_SECONDS) 2>&1 | grep -E "^(fuzz:|Done|FAILURE|==)" ; test $${PIPESTATUS[0]} -eq 0 && echo "fuzz: 0 failures"

# make archive SRC=tree DST=out [CONFIG=run.json]: a reproducible batch run
archive: install
	@test -n "$(SRC)" -a -n "$(DST)" || { echo "usage: make archive SRC=folder DST=folder [CONFIG=run.json]"; exit 2; }
	$(ANIMZ) batch "$(SRC)" "$(DST)" $(if $(CONFIG),--config "$(CONFIG)")

# make verify DST=out [SRC=tree]: checksums and decodability of every container in a tree, and
# with SRC, every frame against its source stage (same relative path, any USD suffix)
verify: install
	@test -n "$(DST)" || { echo "usage: make verify DST=folder [SRC=folder]"; exit 2; }
	@status=0; while IFS= read -r -d '' f; do \
	  rel="$${f#$(DST)/}"; src=""; \
	  if [ -n "$(SRC)" ]; then for ext in usdc usd usda usdz; do \
	    [ -f "$(SRC)/$${rel%.animz}.$$ext" ] && src="$(SRC)/$${rel%.animz}.$$ext" && break; done; fi; \
	  $(ANIMZ) verify "$$f" $${src:+--source "$$src"} || status=1; \
	done < <(find "$(DST)" -name '*.animz' -print0); exit $$status
