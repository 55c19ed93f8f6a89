"""Copy the book build's default observer into the package, so that ``pip install .`` and then
``kkl-fdi detect FILE.csv`` work without building the book.

    python tools/ship_observer.py [ARTIFACTS]      # default: _build/artifacts

Writes ``src/kkl_fdi/data/observer/``: the observer's files (configuration, weights, every threshold
file saved beside it) and ``shipped.json``, which records where they came from (the variant, the git
commit checked out in the tree whose build made them, the CPU, the date) and the SHA-256 of each file,
which ``kkl-fdi`` checks before it uses them. A maintainer runs it after a paper-scale build whose
observer should ship; the build never runs it (a build leaves ``git status`` clean). The book's
observer page compares this build's observer with the shipped one.
"""
from __future__ import annotations

import datetime
import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEST = ROOT / "src" / "kkl_fdi" / "data" / "observer"
sys.path.insert(0, str(ROOT / "src"))
from kkl_fdi.utils import cpu_name  # noqa: E402


def main(argv=None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    art = Path(args[0] if args else ROOT / "_build" / "artifacts")
    default = art / "observers" / "default.json"
    if not default.exists():
        print(f"[ship] {default} missing: build the book first (make book)", file=sys.stderr)
        return 2
    variant = json.loads(default.read_text())["variant"]
    src = art / "observers" / variant
    files = sorted(p for p in src.iterdir() if p.is_file() and p.suffix in (".json", ".pt"))
    if not (src / "config.json").exists() or not (src / "weights.pt").exists():
        print(f"[ship] {src} holds no complete observer (config.json, weights.pt)", file=sys.stderr)
        return 2
    tmp = DEST.with_name(".observer.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for p in files:
        shutil.copy2(p, tmp / p.name)
    tree = art.resolve().parents[1]     # the checkout whose build made the artefacts (<tree>/_build/artifacts)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=tree if (tree / ".git").exists() else ROOT,
                            capture_output=True, text=True).stdout.strip()
    (tmp / "shipped.json").write_text(json.dumps({
        "variant": variant, "reason": json.loads(default.read_text()).get("reason"), "commit": commit,
        "cpu": cpu_name(), "date": datetime.date.today().isoformat(),
        "sha256": {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in files}}, indent=1) + "\n")
    shutil.rmtree(DEST, ignore_errors=True)
    tmp.replace(DEST)
    print(f"[ship] {variant} observer from {src} -> {DEST} ({sum(p.stat().st_size for p in files) / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
