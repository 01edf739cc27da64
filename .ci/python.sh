# Sourced by .ci/setup, .ci/run and .ci/demo: picks the interpreter gazegrasp is installed into.
# An active virtual environment (or $PYTHON) is used as it is; otherwise the repo's own .venv, created on
# first use, so a stock Debian/Ubuntu Python (PEP 668, "externally managed") never gets a pip install.
GG_PY=${PYTHON:-python3}
if ! "$GG_PY" -c 'import sys; sys.exit(0 if sys.prefix != sys.base_prefix else 1)' 2>/dev/null; then
  if [ ! -x .venv/bin/python ]; then
    "$GG_PY" -m venv .venv
  fi
  GG_PY=$PWD/.venv/bin/python
fi
GG_BIN=$(dirname "$("$GG_PY" -c 'import sys; print(sys.executable)')")
export PATH="$GG_BIN:$PATH"
