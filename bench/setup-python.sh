#!/usr/bin/env bash
# Creates .venv with pandas for the ingest benchmark's comparison column.
set -euo pipefail
cd "$(dirname "$0")/.."
[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/python -c "import pandas" 2>/dev/null || .venv/bin/pip install --quiet pandas
.venv/bin/python -c "import pandas; print('pandas', pandas.__version__)"
