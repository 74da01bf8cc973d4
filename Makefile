# npbrs: the two commands of the README set everything up themselves.
VENV ?= .venv
PY := $(VENV)/bin/python
PYTHON312 := $(shell for p in python3.12 python3.13 $$HOME/.pyenv/versions/3.12*/bin/python3.12 /usr/bin/python3.12 /usr/local/bin/python3.12; do \
	  if command -v $$p >/dev/null 2>&1 && $$p -c 'import sys; sys.exit(0 if sys.version_info >= (3, 12) else 1)' 2>/dev/null; then echo $$p; break; fi; done)

.PHONY: demo test test-slow bench bench-peers setup clean

$(VENV)/.installed: pyproject.toml
	@if [ -z "$(PYTHON312)" ]; then echo "npbrs needs Python >= 3.12 (jax >= 0.11 and arviz >= 1.0 require it); none was found on PATH or under ~/.pyenv. Install one and retry." >&2; exit 1; fi
	$(PYTHON312) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test,arm,gym]'
	@touch $@

setup: $(VENV)/.installed

demo: $(VENV)/.installed
	$(VENV)/bin/npbrs demo

test: $(VENV)/.installed
	@# the report test renders the HTML page in Debian's headless Chromium; installed here when missing
	@command -v chromium >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) || \
	  echo "note: chromium not installed; the browser check of the report will be skipped"; }
	@# the arm pictures render offscreen with MUJOCO_GL=egl on Mesa; installed here when missing
	@ldconfig -p 2>/dev/null | grep -q libEGL_mesa || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libegl1 libegl-mesa0 libgl1-mesa-dri >/dev/null) || \
	  echo "note: Mesa EGL not installed; the arm rendering tests will be skipped"; }
	$(PY) -m pytest -q -n 2 --dist loadgroup --no-loadscope-reorder tests

test-slow: $(VENV)/.installed
	$(PY) -m pytest -q -n 2 --dist loadgroup --no-loadscope-reorder -m slow tests

bench: $(VENV)/.installed bench-peers
	$(PY) benchmarks/bench_planning.py
	$(PY) benchmarks/bench_sweeps.py
	$(PY) benchmarks/scaling.py
	$(PY) benchmarks/mocap6.py --seeds 1 --time-limit 600

# the peers run in venvs of their own, used by the benchmark only (never npbrs dependencies); imitation
# needs torch: pin the release whose CPU build the package index here has for Python 3.11
PYTHON311 := $(shell for p in python3.11 $$HOME/.pyenv/versions/3.11*/bin/python3.11; do \
	  if command -v $$p >/dev/null 2>&1; then echo $$p; break; fi; done)
.venv-dynamax/.installed:
	$(PYTHON312) -m venv .venv-dynamax
	.venv-dynamax/bin/pip install -q dynamax "jax==0.12.1" "jaxlib==0.12.1"
	@touch $@
.venv-imitation/.installed:
	@if [ -z "$(PYTHON311)" ]; then echo "the imitation peer needs Python 3.11 (torch 2.13.0 CPU build)" >&2; exit 1; fi
	$(PYTHON311) -m venv .venv-imitation
	.venv-imitation/bin/pip install -q torch==2.13.0
	.venv-imitation/bin/pip install -q imitation
	@touch $@
bench-peers: $(VENV)/.installed .venv-dynamax/.installed .venv-imitation/.installed
	$(PY) benchmarks/peers.py --dynamax-python .venv-dynamax/bin/python --imitation-python .venv-imitation/bin/python

clean:
	rm -rf $(VENV) npbrs-demo .pytest_cache
