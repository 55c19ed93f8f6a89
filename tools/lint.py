"""The repository's static checks, as CI runs them (``make lint``):

* ruff (configured in pyproject.toml) over src/, tests/, tools/, workflow/, perf/ and the
  notebooks' code;
* nbstripout --verify: every committed notebook is stripped (no outputs, no execution counts).

Exit status 1 when either check fails. Run from any directory.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
PATHS = ["src", "tests", "tools", "workflow", "perf", "notebooks"]


def main() -> int:
    rc = 0
    r = subprocess.run([str(BIN / "ruff"), "check", *PATHS], cwd=ROOT)
    if r.returncode:
        print("[lint] ruff found problems (above)", file=sys.stderr)
        rc = 1
    nbs = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "notebooks").glob("*.ipynb"))
    r = subprocess.run([str(BIN / "nbstripout"), "--verify", "--keep-id", *nbs], cwd=ROOT)
    if r.returncode:
        print("[lint] notebooks must be committed without outputs or execution counts: run "
              "`.venv/bin/nbstripout --keep-id notebooks/*.ipynb` (or turn on the pre-commit hooks)",
              file=sys.stderr)
        rc = 1
    if rc == 0:
        print("[lint] ruff and nbstripout: clean")
    return rc


if __name__ == "__main__":
    sys.exit(main())
