"""``railgrip import``: a logged run (CSV or Parquet, one column per channel) into a railgrip
recording (Parquet for a file ending in .parquet or .pq; it needs the ``parquet`` extra).

The column and unit format is :mod:`railgrip.io.importer`'s; each refusal (a missing channel,
a wrong unit, time that does not increase, a gap, a value that is not a number) is one line
on stderr naming the column or row, exit status 1.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from railgrip.sensorsets import SENSOR_SETS


def configure(parser: argparse.ArgumentParser) -> None:
    parser.epilog = (
        "example:\n  railgrip import run.csv --out run.mcap --train T1 --route MLN1 "
        "--sensors inertial\n  railgrip import run.parquet --out run.mcap --train T1 --route MLN1"
        "\n\ncolumns: time_s or time (ISO 8601), chainage_m or "
        "gnss_chainage_m, speed_mps (optional), one 'NAME [UNIT]' per channel of the set"
    )
    parser.add_argument(
        "log",
        type=Path,
        metavar="LOG",
        help="the logged run: CSV, or Parquet (.parquet, .pq; pip install 'railgrip[parquet]')",
    )
    parser.add_argument("--out", type=Path, required=True, metavar="OUT", help="MCAP to write")
    parser.add_argument(
        "--sensors", choices=tuple(SENSOR_SETS), default="inertial", help="the sensor set"
    )
    parser.add_argument("--fleet", default="default", help="fleet id of the recording")
    parser.add_argument("--train", required=True, help="train id")
    parser.add_argument("--route", required=True, help="route id of the chainage")
    parser.add_argument(
        "--direction", type=int, choices=(1, -1), default=1, help="direction along the chainage"
    )


def run(args: argparse.Namespace) -> int:
    from railgrip.errors import RailgripError
    from railgrip.io.importer import import_log

    try:
        n = import_log(
            args.log,
            args.out,
            sensors=args.sensors,
            fleet=args.fleet,
            train=args.train,
            route=args.route,
            direction=args.direction,
        )
    except (OSError, RailgripError) as exc:
        print(f"railgrip import: {args.log}: {exc}", file=sys.stderr)
        return 1
    print(f"imported {args.log} into {args.out}: {n} sensor frames ({args.sensors})")
    return 0
