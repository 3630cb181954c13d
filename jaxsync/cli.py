"""Command line: a thin layer over the public API (ARCHITECTURE.md section 2).

Bad input and refused designs exit with status 2 and one line ``error: ...`` on stderr,
never a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

from .errors import JaxsyncError


def _cmd_design(args: argparse.Namespace) -> int:
    from .design.scenario_design import design, format_report
    from .models import load_scenario

    scenario = load_scenario(args.file)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        d = design(scenario)
    print(format_report(d))
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    if args.json:
        out = Path(args.json)
        if out.parent and not out.parent.exists():
            raise JaxsyncError(f"--json {out}: folder {out.parent} does not exist; create it "
                               f"first")
        out.write_text(json.dumps(d.to_json(), indent=2, allow_nan=False) + "\n")
        print(f"wrote {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxsync",
        description="Scale-free output synchronization with unknown non-uniform input delays.")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("design", help="check the agents, build precompensators, design and "
                                      "certify the protocol")
    p.add_argument("file", help="scenario or study TOML file")
    p.add_argument("--json", metavar="OUT", help="also write the design as JSON")
    p.set_defaults(func=_cmd_design)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except JaxsyncError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
