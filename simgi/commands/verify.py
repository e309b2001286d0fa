"""``simgi verify DIR``: check a dataset folder; exit 0 with a one-line summary, or 1 naming every problem."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from simgi.dataset.verify import verify

NAME = "verify"
HELP = "check a dataset folder (manifest, checksums, sizes, encodings, poses, missing/extra frames)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", metavar="DIR", help="dataset folder")
    p.add_argument("--no-checksums", action="store_true", help="skip the sha256 pass (faster)")
    p.add_argument("--fast", action="store_true", help="skip decoding pixels (headers are still checked)")
    p.add_argument("--allow-incomplete", action="store_true",
                   help="accept an interrupted render (pending frames are not problems)")


def run(args: argparse.Namespace) -> int:
    root = Path(args.dir)
    problems = verify(root, checksums=not args.no_checksums, decode=not args.fast,
                      allow_incomplete=args.allow_incomplete)
    if problems:
        for p in problems:
            print(f"{root}: {p}")
        print(f"FAILED {root}: {len(problems)} problem{'s' * (len(problems) != 1)}")
        return 1
    m = json.loads((root / "manifest.json").read_text())
    done = sum(fr["status"] == "done" for fr in m["frames"])
    what = "sha256 verified" if not args.no_checksums else "checksums not checked"
    # camera, width and height are informative keys (camera.json is the reference): never a crash if absent
    print(f"OK {root}: {done}/{m['n_frames']} frames, {m.get('camera', '?')} {m.get('width', '?')}x"
          f"{m.get('height', '?')}, {len(m['files']) + 1} files, {what}")
    return 0
