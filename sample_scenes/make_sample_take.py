#!/usr/bin/env python3
"""Write the default sample take (what ``make demo`` uses).

    python sample_scenes/make_sample_take.py [--out sample_scenes/default] [--frames 90]

8 cameras in a ring at 648x484, a known 1.75 m super-quadric body doing 3 s of a
range-of-motion exercise (limbs held apart, elbows and knees bending, a slow turn on the
spot: how real capture sessions start, and what model acquisition needs), background
plates, soft shadows, sensor noise, and the ground truth (joints.csv, model.json,
poses.json, per-camera label images).
The generated images are not committed: this script makes them.  Any other synthetic
take: ``mocap synth OUT --help``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "sample_scenes" / "default"))
    ap.add_argument("--frames", type=int, default=90)
    ap.add_argument("--motion", default="rom", help="see mocap synth --help")
    a = ap.parse_args(argv)
    from mocap.cli import main as mocap_main

    return mocap_main(["synth", a.out, "--frames", str(a.frames), "--motion", a.motion])


if __name__ == "__main__":
    sys.exit(main())
