#!/usr/bin/env bash
# The Python client's tests as CI runs them: a venv, a non-editable install
# of the package (stubs generated from proto/ at build time), pytest against
# a real `wysiwyd serve` the tests start themselves.
#
# Needs the binary (target/debug/wysiwyd after `cargo build` or `cargo test`,
# or WYSIWYD_BIN) and .ort/ (scripts/setup-ort.sh, or ORT_DYLIB_PATH). With CI
# set, a missing binary fails the server tests instead of skipping them.
# Extra arguments go to pytest.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
venv="${WYSIWYD_PY_VENV:-$repo/.venv}"

python3 -m venv "$venv"
"$venv/bin/pip" install --quiet --disable-pip-version-check "$here[test]"

set +e
(cd "$repo" && "$venv/bin/python" -m pytest "$here/tests" -q -rxXs -p no:cacheprovider "$@")
rc=$?
set -e
# pytest's 5 is "no tests collected": for CI that is a failure, not a pass.
if [ "$rc" -eq 5 ]; then
    echo "python client: pytest collected no tests" >&2
    exit 1
fi
exit "$rc"
