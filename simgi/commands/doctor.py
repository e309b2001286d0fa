"""``simgi doctor``: library versions, the Mitsuba variant that will be used and why, the libLLVM path."""

from __future__ import annotations

import argparse
import json

NAME = "doctor"
HELP = "print versions, the chosen Mitsuba variant and why, and the libLLVM path"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--variant", default="auto", help="variant to check (default auto)")
    p.add_argument("--json", action="store_true", help="machine-readable output")


def run(args: argparse.Namespace) -> int:
    from simgi.mitsuba import choose_variant, find_libllvm, versions

    vers = versions()
    rep = choose_variant(args.variant)
    if args.json:
        print(json.dumps({"versions": vers, "variant": rep.as_dict(), "libllvm_found": find_libllvm()},
                         indent=1))
        return 0
    for k, v in vers.items():
        print(f"{k:10s} {v}")
    print(f"{'variant':10s} {rep.variant}  ({rep.reason})")
    for v, ok, detail in rep.tried:
        print(f"  tried {v}: {'usable' if ok else 'not usable'} - {detail}")
    print(f"{'libLLVM':10s} {rep.libllvm or 'none'}  ({rep.libllvm_origin})")
    return 0
