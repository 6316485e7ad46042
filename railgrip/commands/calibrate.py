"""Regenerate the interpretation's calibration from simulation.

Simulates the Mk.3 over the calibrated speeds (5-45 m/s), irregularity scales and adhesion
levels on straight track, then in constant curves and braking (the condition cells), runs
the operational KBF and post-processing, and writes the class-conditional feature
statistics to ``--out`` (default ``calibration_mk3.json`` in the user data folder,
``$XDG_DATA_HOME/railgrip``; never the installed package). ``railgrip lsq --calibration FILE``
uses it; the shipped calibration stays as it is. See :mod:`railgrip.reproduce.calibration`.
"""

from __future__ import annotations

import sys
from pathlib import Path

from railgrip.resources import user_data_dir


def configure(parser) -> None:
    parser.add_argument(
        "--out",
        type=Path,
        default=user_data_dir() / "calibration_mk3.json",
        metavar="FILE",
        help="calibration file to write",
    )
    parser.add_argument(
        "--straight-from",
        type=Path,
        default=None,
        metavar="FILE",
        help="take the straight constant-speed cells from this calibration (no conditions) "
        "instead of simulating them again",
    )
    parser.add_argument(
        "--missing-from",
        type=Path,
        default=None,
        metavar="FILE",
        help="keep this calibration's cells bit for bit and simulate only the braking runs "
        "of the condition planes it does not calibrate (its missing braking nodes "
        "included), merged in",
    )
    parser.add_argument("--jobs", type=int, default=1, metavar="J", help="worker processes")
    parser.add_argument(
        "--straight-only",
        action="store_true",
        help="the straight constant-speed cells only (no curve and braking cells)",
    )


def run(args) -> int:
    from railgrip.reproduce.calibration import calibrate

    calibrate(
        args.out,
        progress=lambda s: print(s, file=sys.stderr, flush=True),
        straight_from=args.straight_from,
        conditions=not args.straight_only,
        missing_from=args.missing_from,
        jobs=args.jobs,
    )
    print(f"use it with: railgrip lsq --calibration {args.out}")
    return 0
