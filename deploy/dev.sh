#!/usr/bin/env bash
# Set up a fresh checkout and run one job in it.
#
#   bash deploy/dev.sh demo [luvd demo flags]   # the simulated rig, end to end
#   bash deploy/dev.sh test [pytest flags]      # the test suite
#   bash deploy/dev.sh bench [luvd bench flags] # e.g. bench cycle --json
#
# Everything goes into .venv next to this checkout; running it again only
# installs what changed. Needs Python 3.11+ and the PyPI registry.
set -euo pipefail
cd "$(dirname "$0")/.."

job="${1:-}"
[ -n "$job" ] && shift
python="${PYTHON:-python3}"

if ! "$python" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then
  echo "luvd needs Python 3.11 or newer; $python is $("$python" --version 2>&1)" >&2
  exit 2
fi
if [ ! -x .venv/bin/python ]; then
  "$python" -m venv .venv
fi
# torch comes with the optional [train] extra (training, evaluation, live
# inference; the daemon, labeller and store never import it). Pin the CPU
# build that lies on this machine's disk first: a bare "torch" would
# download several GB of CUDA.
.venv/bin/pip install --quiet --disable-pip-version-check torch==2.13.0
.venv/bin/pip install --quiet --disable-pip-version-check -e ".[dev,train]"
# Compiled once here: every daemon, worker and CLI process imports luvd, and
# where PYTHONDONTWRITEBYTECODE is set (as on many CI images) each would
# otherwise compile all of it again at start.
.venv/bin/python -m compileall -q -j 0 luvd clients >/dev/null

# Debian packages the tests need: chromium for the viewer's browser tests,
# driven through Playwright (never "playwright install": it downloads a
# browser from the internet), and systemd-analyze to check the units.
if [ "$job" = test ]; then
  debs=()
  [ -x "${LUVD_CHROMIUM:-/usr/bin/chromium}" ] || debs+=(chromium)
  command -v systemd-analyze >/dev/null || debs+=(systemd)
  if [ ${#debs[@]} -gt 0 ]; then
    echo "installing Debian packages for the tests: ${debs[*]}" >&2
    sudo=""
    [ "$(id -u)" -ne 0 ] && sudo="sudo"
    apt_install() {
      $sudo env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${debs[@]}" >/dev/null
    }
    apt_install || { $sudo apt-get update -qq && apt_install; }
  fi
fi

case "$job" in
  demo)  exec .venv/bin/luvd demo "$@" ;;
  test)
    # The habits CI keeps, all configured in pyproject.toml, then the suite.
    .venv/bin/ruff check luvd clients tests docs
    .venv/bin/ruff format --check luvd clients tests docs
    .venv/bin/mypy
    .venv/bin/lint-imports
    exec .venv/bin/python -m pytest "$@" ;;
  bench) exec .venv/bin/luvd bench "$@" ;;
  *) echo "usage: bash deploy/dev.sh demo|test|bench [args...]" >&2; exit 2 ;;
esac
