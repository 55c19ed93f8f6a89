"""``kkl-fdi`` command line. Sub-commands arrive with the FDI issue; ``info`` shows the artefacts."""
from __future__ import annotations

import argparse
import json
import sys


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="kkl-fdi", description="Sensor FDI with neural KKL observers")
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("info", help="show where artefacts live and which observer is the default")
    p.add_argument("--artifacts", help="artefact folder (default: $KKL_FDI_ARTIFACTS or _build/artifacts)")
    a = ap.parse_args(argv)
    if a.cmd == "info":
        from . import pipeline
        from .artifacts import artifacts_dir
        out = {"artifacts": str(artifacts_dir(a.artifacts))}
        try:
            out["default_observer"] = pipeline.default_variant(a.artifacts)
        except FileNotFoundError as e:
            out["default_observer"] = None
            out["note"] = str(e)
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
