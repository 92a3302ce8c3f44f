# Sourced by scripts/demo and scripts/test: create .venv if absent and install the
# project into it. Idempotent: re-installs only when pyproject.toml changed.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
PY="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  echo "[setup] creating .venv with $($PY --version 2>&1)" >&2
  "$PY" -m venv .venv
fi
STAMP=".venv/.sdff-installed"
HASH="$(sha256sum pyproject.toml | cut -d' ' -f1)"
if [ ! -f "$STAMP" ] || [ "$(cat "$STAMP")" != "$HASH" ] || ! .venv/bin/python -c "import sdff, hil" 2>/dev/null; then
  echo "[setup] installing sdff-hil and its dependencies into .venv (first run takes a few minutes)" >&2
  .venv/bin/python -m pip install -q --upgrade pip >&2
  .venv/bin/python -m pip install -q -e '.[test]' >&2
  echo "$HASH" > "$STAMP"
fi
export PATH="$ROOT/.venv/bin:$PATH"
export MPLBACKEND="${MPLBACKEND:-Agg}"
# The browser test (tests/test_rerun_web.py) opens Rerun's web viewer in headless Chromium:
# Debian's chromium (apt) and Playwright for Python (pip, no browser download). Only for
# scripts/test (or SDFF_SETUP_BROWSER=1); quick when both are there. A failure is reported,
# and the browser test then fails with the same message.
if [ "${SDFF_SETUP_BROWSER:-}" = 1 ] || [ "$(basename "${BASH_SOURCE[1]:-}")" = test ]; then
  if [ ! -x /usr/bin/chromium ]; then
    echo "[setup] installing chromium (apt-get) for the Rerun web viewer test" >&2
    if ! command -v apt-get >/dev/null 2>&1; then
      echo "[setup] warning: no apt-get; install chromium by hand or tests/test_rerun_web.py fails" >&2
    elif ! { DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium >&2 ||
             { apt-get update -q >&2 && DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium >&2; }; }; then
      echo "[setup] warning: apt-get could not install chromium; tests/test_rerun_web.py will fail" >&2
    fi
  fi
  # scripts/bench_soak.py's smoke test measures the kernel's latency floor with cyclictest
  # (Debian's rt-tests); without it the test reports "cyclictest unavailable" and passes.
  if ! command -v cyclictest >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1; then
    echo "[setup] installing rt-tests (apt-get: cyclictest) for scripts/bench_soak.py" >&2
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q rt-tests >&2 ||
      echo "[setup] warning: apt-get could not install rt-tests; bench_soak reports cyclictest unavailable" >&2
  fi
  if ! .venv/bin/python -c "import playwright.sync_api" 2>/dev/null; then
    echo "[setup] installing playwright (pip) for the Rerun web viewer test" >&2
    .venv/bin/python -m pip install -q playwright >&2 ||
      echo "[setup] warning: pip could not install playwright; tests/test_rerun_web.py will fail" >&2
  fi
fi
