"""Simulate one Mk.3 run on a synthetic track and write it as an MCAP recording.

Examples::

    railgrip simulate --level vlow --scale full --duration 30 --out run.mcap
    railgrip simulate --step dry:vlow@15 --out step.mcap
    railgrip simulate --level dry --noise 1e-5 --odometry-offset 5 --odometry-scale 0.01 ...
    railgrip simulate --v-from 0 --v-to 40 --accel 0.8 --ramp-at 5 --duration 60 --out acc.mcap

The recording holds the sensor frames (``railgrip/<fleet>/train/<train>/sensors``) and, on
their own channel, the truth (``.../truth``), with the wheel slides of a braking profile
(``--v-to`` below ``--v-from``: the Mk.3 is a trailer, it brakes but never drives). The
track irregularity is written beside it (``<out>.track.npz`` unless ``--track-out``), ready
for ``railgrip trackstore``.

The messages carry stream time (``t0_ns`` from 0); the file's log times put it on a wall clock,
stream time 0 at ``--start`` (ISO 8601, default :data:`railgrip.io.recording.DEFAULT_START`),
and its metadata says where (``time_base_ns``), so Foxglove and ``railgrip recording info``
show a date rather than 1970.
"""

from __future__ import annotations

import dataclasses
import json
import re
import sys
from pathlib import Path

import numpy as np

from railgrip.errors import ConfigError, RailgripError
from railgrip.physics.journey import ChainagePatch, Journey
from railgrip.physics.params import ContactParams, VehicleSetup
from railgrip.physics.profile import SpeedProfile
from railgrip.physics.sensors import (
    PART_RATE_HZ,
    MemsSensors,
    MemsStream,
    Odometry,
    SensorNoise,
    SlideLog,
    channel_truth,
)
from railgrip.physics.simulate import SimConfig, simulate
from railgrip.physics.track import save, synthesize
from railgrip.records import LEVELS
from railgrip.sensorsets import SENSOR_SETS

X_START_M = 50.0  # [m] chainage of the body centre at t = 0

EXAMPLES = """\
examples:
  railgrip simulate --level vlow --scale full --duration 30 --out run.mcap
  railgrip simulate --step dry:vlow@15 --out step.mcap
  railgrip simulate --noise 1e-5 --odometry-offset 5 --odometry-scale 0.01 --out noisy.mcap
  railgrip simulate --v-from 0 --v-to 40 --accel 0.8 --ramp-at 5 --duration 60 --out acc.mcap
  railgrip simulate --v-from 30 --v-to 0 --accel 0.8 --ramp-at 5 --duration 50 --out stop.mcap"""


def parse_step(text: str) -> tuple[str, str, float]:
    """``"dry:vlow@15"`` -> ("dry", "vlow", 15.0)."""
    m = re.fullmatch(r"(\w+):(\w+)@([0-9.]+)", text or "")
    if not m or m[1] not in LEVELS or m[2] not in LEVELS:
        raise ConfigError(
            f"--step {text!r}: expected FROM:TO@SECONDS with levels from {', '.join(LEVELS)}"
            ", e.g. dry:vlow@15"
        )
    return m[1], m[2], float(m[3])


def _scale(text: str):
    if text in ("full", "half", "double"):
        return text
    try:
        return float(text)
    except ValueError:
        raise ConfigError(f"--scale {text!r}: expected full, half, double or a number") from None


def speed_profile(args) -> SpeedProfile | None:
    """The speed profile of ``--v-from/--v-to/--accel/--ramp-at``, or None (constant speed)."""
    if args.v_from is None and args.v_to is None:
        return None
    if args.v_from is None or args.v_to is None:
        raise ConfigError("a speed profile needs both --v-from and --v-to [m/s]")
    for name, v in (("--v-from", args.v_from), ("--v-to", args.v_to)):
        if not (0.0 <= v <= 60.0):
            raise ConfigError(f"{name} {v:g}: expected a speed in 0..60 m/s")
    if not (0.05 <= args.accel <= 1.5):
        raise ConfigError(
            f"--accel {args.accel:g}: expected a rate in 0.05..1.5 m/s^2 (typically 0.3-1.0)"
        )
    if not (0.0 <= args.ramp_at < args.duration):
        raise ConfigError(f"--ramp-at {args.ramp_at:g}: expected 0 <= S < --duration")
    if args.v_from == args.v_to:
        raise ConfigError("--v-from and --v-to are equal: use --speed for a constant speed")
    # at chainage X_START_M (path 0) at t = 0, at v_from until the ramp
    s_ramp = args.v_from * args.ramp_at
    return SpeedProfile.ramp(
        args.v_from, args.v_to, args.accel, t_start_s=args.ramp_at, s0_m=s_ramp
    )


def configure(parser) -> None:
    parser.epilog = EXAMPLES
    g = parser.add_mutually_exclusive_group()
    g.add_argument("--level", choices=LEVELS, default="dry", help="static adhesion level")
    g.add_argument("--step", metavar="FROM:TO@S", help="level step in time, e.g. dry:vlow@15")
    parser.add_argument(
        "--scale", default="full", help="irregularity scale: full, half, double or a factor"
    )
    parser.add_argument("--duration", type=float, default=30.0, metavar="S", help="run length [s]")
    parser.add_argument(
        "--speed",
        type=float,
        default=20.0,
        metavar="V",
        help="constant train speed [m/s] (ignored with --v-from/--v-to)",
    )
    parser.add_argument(
        "--v-from",
        type=float,
        metavar="V0",
        help="speed profile: start at V0 [m/s] (0: standing), change to --v-to at --accel",
    )
    parser.add_argument("--v-to", type=float, metavar="V1", help="speed profile: final speed [m/s]")
    parser.add_argument(
        "--accel",
        type=float,
        default=0.8,
        metavar="A",
        help="speed profile: acceleration or braking rate [m/s^2], typically 0.3-1.0",
    )
    parser.add_argument(
        "--ramp-at",
        type=float,
        default=0.0,
        metavar="S",
        help="speed profile: time the speed change starts [s]",
    )
    parser.add_argument("--seed", type=int, default=2012, metavar="N", help="irregularity seed")
    parser.add_argument(
        "--noise",
        type=float,
        default=0.0,
        metavar="STD",
        help="sensor noise std of displacement/yaw channels [m, rad]; rates get 10x "
        "(SensorNoise.realistic; the operational chain assumes 1e-5)",
    )
    parser.add_argument("--noise-seed", type=int, default=0, metavar="N", help="noise seed")
    parser.add_argument(
        "--sensors",
        choices=tuple(SENSOR_SETS),
        default="ideal",
        help="sensor set of the frames (railgrip/sensorsets.py): ideal (the model's states "
        "with --noise) or inertial (MEMS parts of the ADIS16470's figures at their 500 Hz, "
        "averaged and decimated to --rate, drawn from --noise-seed; --noise does not apply)",
    )
    parser.add_argument(
        "--odometry-offset", type=float, default=0.0, metavar="M", help="odometry offset [m]"
    )
    parser.add_argument(
        "--odometry-scale",
        type=float,
        default=0.0,
        metavar="E",
        help="odometry scale error [-], e.g. 0.01 = 1 %%",
    )
    parser.add_argument(
        "--conicity",
        type=float,
        default=ContactParams().conicity,
        metavar="C",
        help="equivalent conicity [-]",
    )
    parser.add_argument("--rate", type=float, default=100.0, metavar="HZ", help="sensor rate [Hz]")
    parser.add_argument("--frame", type=int, default=10, metavar="N", help="samples per message")
    parser.add_argument("--fleet", default="default", help="fleet name of the message keys")
    parser.add_argument("--train", default="sim", help="train id")
    parser.add_argument("--route", default="sim", help="route id")
    parser.add_argument("--no-truth", action="store_true", help="leave out the truth channel")
    parser.add_argument(
        "--out", type=Path, required=True, metavar="FILE", help="MCAP file to write"
    )
    parser.add_argument(
        "--track-out", type=Path, metavar="FILE", help="track file (default: <out>.track.npz)"
    )
    parser.add_argument(
        "--start",
        metavar="ISO8601",
        default=None,
        help="wall-clock time of stream time 0 in the file's log times, e.g. "
        "2024-11-04T07:00:00Z (UTC without an offset; default: the fixed DEFAULT_START of "
        "railgrip.io.recording, 2024-11-04T07:00:00Z)",
    )


def _measured(args, journey: Journey, setup: VehicleSetup):
    """(the simulation at ``--rate``, what the sensors of ``--sensors`` measure of it).

    ideal: the model's outputs with :meth:`SensorNoise.realistic` of ``--noise``. inertial:
    the run simulated at the parts' rate (:data:`PART_RATE_HZ`, D times ``--rate``), its
    channels' truth (:func:`channel_truth`) measured by one :class:`MemsStream` (the parts
    powered on once, drawn from ``--noise-seed``), the truth kept at every D-th sample, the
    output sample k at part sample k D (as ``railgrip fleet simulate`` measures a train).
    """
    rng = np.random.default_rng(args.noise_seed)
    if args.sensors == "ideal":
        cfg = SimConfig(duration_s=args.duration, rate_hz=args.rate, setup=setup)
        res = simulate(journey.vehicle_run(), cfg).vehicle(0)
        return res, SensorNoise.realistic(args.noise).apply(res.outputs[0], rng)
    mems = MemsSensors(part_rate_hz=PART_RATE_HZ)
    D = mems.decimation(args.rate)
    cfg = SimConfig(duration_s=args.duration, rate_hz=args.rate * D, setup=setup)
    hi = simulate(journey.vehicle_run(), cfg).vehicle(0)
    truth = channel_truth(hi, mems.sensors, setup)[0]
    T = truth.shape[0] // D * D
    measured = MemsStream(mems, args.rate, rng).feed(truth[:T])
    # the truth at --rate: every D-th sample of each (N, T, ...) array, t_s (T,) alike
    every = {f.name: getattr(hi, f.name) for f in dataclasses.fields(hi)}
    for name, a in every.items():
        if name == "t_s":
            every[name] = a[:T:D]
        elif name != "final_state":
            every[name] = a[:, :T:D]
    return dataclasses.replace(hi, **every), measured


def run(args) -> int:
    from railgrip.io.frames import TrainStream, frames
    from railgrip.io.recording import DEFAULT_START, TIME_BASE_KEY, RecordingWriter, parse_start

    if args.frame < 1:
        raise ConfigError("--frame must be >= 1")
    start = DEFAULT_START if args.start is None else args.start
    try:
        base_ns = parse_start(start)
    except RailgripError as exc:
        raise ConfigError(f"--start: {exc}") from None
    base, patches = args.level, ()
    if args.step:
        base, to, at = parse_step(args.step)
        patches = (ChainagePatch(to, -1e12, 1e12, t_from_s=at),)
    setup = VehicleSetup(contact=ContactParams(conicity=args.conicity))
    profile = speed_profile(args)
    if profile is None:
        distance, what = args.speed * args.duration, f"at {args.speed:g} m/s"
    else:
        distance = float(profile.at(args.duration)[0])
        what = f"from {args.v_from:g} to {args.v_to:g} m/s at {args.accel:g} m/s^2"
    length = max(X_START_M + distance * 1.05 + 200.0, 500.0)
    track = synthesize(args.route, length, seed=args.seed, scale=_scale(args.scale))
    speed = None if profile is not None else args.speed
    journey = Journey(
        track, X_START_M, 1, speed, args.duration, base, patches, setup=setup, profile=profile
    )
    print(f"simulating {args.duration:g} s {what} ...", file=sys.stderr)
    res, measured = _measured(args, journey, setup)
    odo = Odometry(args.odometry_offset, args.odometry_scale)
    v_true = args.speed if profile is None else res.v_mps[0]
    x_true, x_tag, v_tag = odo.tag(res.s_m[0], v_true, X_START_M, 1)
    axles = x_true[:, None] + np.array(setup.vehicle.wheelset_offsets)[None, :]
    slides = SlideLog(args.rate).feed(0, res.slide[0], axles, final=True)
    stream = TrainStream(
        fleet=args.fleet,
        train=args.train,
        route=args.route,
        direction=1,
        rate_hz=args.rate,
        t0_s=0.0,
        measured=measured,
        chainage_tag_m=x_tag,
        speed_tag_mps=v_tag,
        chainage_true_m=x_true,
        force_y_N=res.force_y_N[0],
        moment_z_Nm=res.moment_z_Nm[0],
        level=res.level[0],
        mu=res.mu[0],
        d_m=res.d_m[0],
        slides=tuple(slides),
        sensors=args.sensors,
    )
    track_out = args.track_out or args.out.with_suffix(".track.npz")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    save(track, track_out)
    meta = {
        "kind": "railgrip simulate",
        "argv": json.dumps(sys.argv[1:]),
        "level": base,
        "step": args.step or "",
        "scale": str(args.scale),
        "duration_s": str(args.duration),
        "speed_mps": str(args.speed),
        "seed": str(args.seed),
        "noise_std": str(args.noise),
        "noise_seed": str(args.noise_seed),
        "sensors": args.sensors,
        "odometry_offset_m": str(args.odometry_offset),
        "odometry_scale_error": str(args.odometry_scale),
        "conicity": str(args.conicity),
        "rate_hz": str(args.rate),
        "fleet": args.fleet,
        "train": args.train,
        "route": args.route,
        "track_file": track_out.name,
        "start": start,
        TIME_BASE_KEY: str(base_ns),
    }
    if profile is not None:
        meta["speed_mps"] = ""
        meta.update(
            v_from_mps=str(args.v_from),
            v_to_mps=str(args.v_to),
            accel_mps2=str(args.accel),
            ramp_at_s=str(args.ramp_at),
        )
    n = 0
    with RecordingWriter(args.out, metadata=meta) as w:
        for key, log_ns, msg in frames(stream, args.frame, truth=not args.no_truth):
            w.write(key, msg, base_ns + log_ns)
            n += 1
    if slides:
        print(f"{len(slides)} wheel slide(s) logged in the truth", file=sys.stderr)
    print(f"wrote {n} messages to {args.out} and the track to {track_out}")
    return 0
