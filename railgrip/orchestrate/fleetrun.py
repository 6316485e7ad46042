"""``railgrip fleet run``: a whole scenario through the real pipeline, then the picture.

1. simulate the scenario into ``DIR`` (or reuse it when ``DIR/simulated.json`` matches the
   scenario file's hash);
2. write ``pipeline.toml`` (trackstore on ``DIR/tracks.npz``, kbf, lsq, aggregator with its
   snapshot and history in the run's working folder, and the live view, ``railgrip web``,
   on the same history and a free loopback port unless given one) with a router on
   ``--listen`` (default a free loopback port), and start it with ``railgrip up`` (one child
   process; its log in ``pipeline.log``); once every service is up, the live view's URL is
   logged;
3. replay every train's recording together at ``--rate`` times real time;
4. wait until the pipeline has drained (every service's counters still and queues empty);
5. query the aggregator for the picture and write ``network.json``, ``alerts.json``,
   ``network.png`` and ``score.json``; stop the pipeline.

``--offline`` instead runs the scenario through :func:`railgrip.fleet.offline.offline_run`
in this process: the simulation in memory (no recordings written) and the services' steps on
the same frames, no zenoh; it writes the same files, and the same picture.

Results are all or nothing
--------------------------
A run works in ``DIR/run.partial/`` and removes ``DIR/run.json`` before it changes anything
else in ``DIR``. Once every output is written it moves them into ``DIR``, removes
``run.partial/`` and writes ``DIR/run.json`` last (atomically): the mode, the scenario's hash
and the SHA-256 of ``network.json``, ``alerts.json`` and ``history.jsonl``. :func:`check_run`
(``railgrip fleet score``) accepts a folder only with a ``run.json`` whose hashes match and no
``run.partial/``; a folder that was only simulated, a run that was interrupted or failed
(its files and ``pipeline.log`` stay in ``run.partial/``) and a result changed after the run
are refused with a one-line reason.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

from railgrip.errors import ConfigError, RailgripError
from railgrip.orchestrate.fleetdir import (
    DERIVED,
    LOGS,
    MARKER,
    PARTIAL,
    RESULTS,
    Progress,
    reusable,
    scenario_hash,
    simulate_to_dir,
    truth_dict,
)

SERVICES = ("trackstore", "kbf", "lsq", "aggregator", "web")
MARKER_FORMAT = "railgrip.FleetRun/2"
#: [s] how long the services may take to come up (a first start compiles the kernels)
COME_UP_S = 120.0
#: keys of a network.json entry
SEGMENT_KEYS = (
    "route",
    "segment",
    "from_m",
    "to_m",
    "class",
    "mu_estimate",
    "confidence",
    "n_passes",
    "trains",
    "last_update_s",
)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listen_endpoint(listen: str | None) -> str:
    """The router endpoint of a run: ``listen`` checked (a loopback ``tcp/HOST:PORT`` that
    nothing listens on), or ``tcp/127.0.0.1:<a free port>`` when None. ConfigError naming
    ``--listen`` otherwise."""
    if listen is None:
        return f"tcp/127.0.0.1:{free_port()}"
    from railgrip.io.bus import parse_endpoint

    try:
        ep = parse_endpoint(listen, role="listen")
    except ConfigError as exc:
        raise ConfigError(f"--listen: {exc}") from None
    if ep.port == 0:
        raise ConfigError(
            f"--listen {listen}: give a port number (the services must know where to connect),"
            " or leave --listen out to take a free port"
        )
    if not ep.is_loopback:
        raise ConfigError(
            f"--listen {listen}: the run's pipeline stays on this machine; give a loopback "
            "address such as tcp/127.0.0.1:7450"
        )
    if ep.protocol == "tcp" and not port_is_free(ep.host, ep.port):
        raise ConfigError(
            f"--listen {listen}: port {ep.port} on {ep.host} is in use by another process; "
            "give a free one with --listen tcp/127.0.0.1:PORT, or leave --listen out to take "
            "a free port"
        )
    return listen


def port_is_free(host: str, port: int) -> bool:
    """Whether a TCP server could listen on ``host:port`` now (as the router would: with
    SO_REUSEADDR, so connections of an earlier run in TIME_WAIT do not count)."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror:
        return False
    family, _, _, _, addr = infos[0]
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(addr)
            s.listen(1)
        except OSError:
            return False
    return True


def railgrip_command(*args: str) -> list[str]:
    """``railgrip ARGS`` as a command line for this interpreter."""
    return [sys.executable, "-m", "railgrip.cli", *args]


def stop_pipeline(up: subprocess.Popen, grace_s: float = 30.0) -> None:
    """Stop a ``railgrip up`` started with ``start_new_session=True``: SIGINT to its process
    group (it stops its services in order), SIGKILL after ``grace_s`` or at a second Ctrl-C;
    reaps it."""
    if up.poll() is not None:
        return
    os.killpg(up.pid, signal.SIGINT)
    try:
        up.wait(grace_s)
    except subprocess.TimeoutExpired:
        os.killpg(up.pid, signal.SIGKILL)
        up.wait()
    except KeyboardInterrupt:
        os.killpg(up.pid, signal.SIGKILL)
        up.wait()
        raise


def write_pipeline(
    out: Path,
    fleet: str,
    endpoint: str,
    tracks: Path | None = None,
    lsq_shards: list[list[str]] | None = None,
    http: str = "127.0.0.1:0",
) -> Path:
    """``out/pipeline.toml``: router on ``endpoint``, trackstore, kbf, lsq, aggregator (its
    snapshot and history in ``out``) and the live view (``railgrip web`` listening on
    ``http``, HOST:PORT, reading that history on start), all on the track file ``tracks``
    (default ``out/tracks.npz``). ``lsq_shards`` (lists of train ids) runs one lsq worker
    per shard instead of one for every train. Creates the history file empty when there is
    none, so that the live view, started beside the aggregator, finds it."""
    tracks = str((tracks or out / "tracks.npz").resolve())
    history = (out / "history.jsonl").resolve()
    history.touch()
    lsq = ""
    if lsq_shards:
        shards = ", ".join('"' + ",".join(ids) + '"' for ids in lsq_shards)
        lsq = f"workers = {len(lsq_shards)}\nshards = [{shards}]\n"
    text = f"""# written by railgrip fleet run
fleet = "{fleet}"

[router]
listen = "{endpoint}"

[[service]]
name = "trackstore"
args = ["--tracks", "{tracks}"]

[[service]]
name = "kbf"

[[service]]
name = "lsq"
{lsq}
[[service]]
name = "aggregator"
args = ["--tracks", "{tracks}", "--snapshot", "{(out / "picture.json").resolve()}",
        "--history", "{history}"]

[[service]]
name = "web"
args = ["--tracks", "{tracks}", "--history", "{history}", "--http", "{http}"]
"""
    path = out / "pipeline.toml"
    path.write_text(text)
    return path


# --------------------------------------------------------------------------------------
# The pipeline
# --------------------------------------------------------------------------------------


class _Stats:
    """Counters of the live services, through one client session."""

    def __init__(self, endpoint: str, fleet: str, wait_s: float = 10.0):
        from railgrip.io.bus import Bus, BusOptions

        self.fleet = fleet
        self._cm = Bus.open(BusOptions(connect=(endpoint,), fleet=fleet, wait_router_s=wait_s))
        self.bus = self._cm.__enter__()

    def rows(self) -> dict[str, dict]:
        from railgrip.services.status import collect_status

        return {r.name: r.as_dict() for r in collect_status(self.bus, self.fleet, 1.0)}

    def close(self) -> None:
        self._cm.__exit__(None, None, None)


def _log_error(log_path: Path) -> str:
    """The last error line of a pipeline log (what made it stop), or ''."""
    try:
        lines = log_path.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    hits = [ln.strip() for ln in lines if "error" in ln.lower()]
    return hits[-1] if hits else ""


def _connect(
    endpoint: str, fleet: str, timeout_s: float, up: subprocess.Popen, log_path: Path
) -> _Stats:
    """A session on the router that ``up`` starts, as soon as it accepts one; fails at once
    when ``up`` stops first, else after ``timeout_s`` [s]."""
    deadline = time.monotonic() + timeout_s
    while True:
        if up.poll() is not None:
            raise RailgripError(
                f"the pipeline stopped (exit {up.returncode}) before its router accepted a "
                f"session; its log is {log_path}"
            )
        try:
            return _Stats(endpoint, fleet, wait_s=1.0)
        except ConfigError:
            if time.monotonic() >= deadline:
                raise


def _wait_alive(
    stats: _Stats, names, timeout_s: float, up: subprocess.Popen, log_path: Path, log=print
):
    """Until every service in ``names`` reports its counters; says which ones it still waits
    for every 15 s (a first start compiles the numerical kernels, which takes a while)."""
    t0 = time.monotonic()
    next_note = t0 + 15.0
    missing = list(names)
    while time.monotonic() < t0 + timeout_s:
        if up.poll() is not None:
            why = _log_error(log_path)
            raise RailgripError(
                f"the pipeline stopped (exit {up.returncode})"
                + (f": {why}" if why else "")
                + f"; its log is {log_path}"
            )
        rows = stats.rows()
        missing = [n for n in names if not (n in rows and "received" in rows[n])]
        if not missing:
            return
        if time.monotonic() >= next_note:
            log(f"waiting for {', '.join(missing)} to come up ({time.monotonic() - t0:.0f} s)")
            next_note += 15.0
        time.sleep(0.3)
    raise RailgripError(
        f"{', '.join(missing)} did not come up within {timeout_s:.0f} s; see {log_path}"
    )


def _wait_drained(stats: _Stats, names, timeout_s: float, log=print) -> dict:
    """Until every service's received/published are unchanged and its queue empty 3 times."""
    t_end = time.monotonic() + timeout_s
    last, still = None, 0
    while time.monotonic() < t_end:
        rows = stats.rows()
        snap = {}
        for n in names:
            r = rows.get(n, {})
            snap[n] = (r.get("received"), r.get("published"), r.get("extra", {}).get("queue_depth"))
        quiet = all(v[2] in (0, 0.0, None) for v in snap.values())
        still = still + 1 if (snap == last and quiet) else 0
        if still >= 3:
            return rows
        last = snap
        time.sleep(1.0)
    raise RailgripError(f"the pipeline did not drain within {timeout_s:.0f} s: {last}")


def _query_picture(stats: _Stats) -> list[dict]:
    """The aggregator's observed segments, each its record's JSON view (``to_jsonable``),
    in route and segment order: ``network.json``."""
    from railgrip.io.codec import decode, to_jsonable
    from railgrip.io.keys import network_key
    from railgrip.records import NetworkSegment

    replies = stats.bus.get(network_key(stats.fleet, "*", "*"), 10.0)
    segs = [decode(payload, NetworkSegment) for _key, payload in replies]
    segs.sort(key=lambda s: (s.route, s.segment))
    return [to_jsonable(s) for s in segs]


def view_address(http: str | None) -> tuple[str, str]:
    """(HOST:PORT the live view listens on, its URL): ``http`` checked (a loopback address,
    as ``railgrip web --http`` takes it), or 127.0.0.1 and a free port when None."""
    from railgrip.services.web import parse_http

    if http is None:
        http = f"127.0.0.1:{free_port()}"
    host, port = parse_http(http)
    if port == 0:
        port = free_port()
    name = f"[{host}]" if ":" in host else host
    return f"{name}:{port}", f"http://{name}:{port}/"


def _run_pipeline(
    sc,
    out: Path,
    work: Path,
    endpoint: str,
    rate: float,
    timeout_s: float,
    log,
    http: str | None = None,
) -> tuple[list[dict], dict]:
    """Steps 2-5 over real processes; (picture, the services' counters). The aggregator's
    history is in ``work/history.jsonl``; the live view listens on ``http`` (HOST:PORT,
    default a free loopback port)."""
    listen_http, url = view_address(http)
    pipeline = write_pipeline(work, sc.fleet, endpoint, tracks=out / "tracks.npz", http=listen_http)
    log_path = work / "pipeline.log"
    t0 = time.monotonic()
    with open(log_path, "w") as plog:
        up = subprocess.Popen(
            railgrip_command("up", str(pipeline), "--no-standby"),
            stdout=plog,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        stats = None
        try:
            stats = _connect(endpoint, sc.fleet, COME_UP_S, up, log_path)
            _wait_alive(stats, SERVICES, COME_UP_S, up, log_path, log)
            log(f"live view: {url} (while the run lasts)")
            log(
                f"pipeline up on {endpoint} ({time.monotonic() - t0:.1f} s); replaying "
                f"{len(sc.trains)} trains at {rate:g}x (about "
                f"{sc.duration_s / rate:.0f} s)"
            )
            files = [str(out / "trains" / f"{t.id}.mcap") for t in sc.trains]
            try:
                rep = subprocess.run(
                    railgrip_command(
                        "replay",
                        *files,
                        "--rate",
                        str(rate),
                        "--connect",
                        endpoint,
                        "--fleet",
                        sc.fleet,
                    ),
                    stdout=subprocess.PIPE,
                    stderr=None,
                    text=True,
                    timeout=timeout_s,
                )
            except subprocess.TimeoutExpired:
                raise RailgripError(
                    f"the replay did not end within --timeout {timeout_s:g} s"
                ) from None
            if rep.returncode != 0:
                raise RailgripError(f"replay failed (exit {rep.returncode})")
            log(rep.stdout.strip().splitlines()[-1] if rep.stdout.strip() else "replay done")
            log("waiting for the pipeline to process the last frames")
            rows = _wait_drained(stats, SERVICES, timeout_s, log)
            segments = _query_picture(stats)
        finally:
            if stats is not None:
                stats.close()
            stop_pipeline(up)
    return segments, rows


def _run_offline(sc, work: Path, log) -> tuple[list[dict], dict]:
    """Steps 2-5 in this process (:func:`railgrip.fleet.offline.offline_run`); (picture,
    counters). Writes ``work/history.jsonl`` as the aggregator does."""
    from railgrip.fleet.offline import offline_run
    from railgrip.io.codec import to_jsonable
    from railgrip.services.aggregator import History

    run = offline_run(sc, progress=Progress("offline chain"))
    history = History(work / "history.jsonl")
    try:
        history.write(run.outputs)
    finally:
        history.close()
    segments = [to_jsonable(s) for s in run.picture.segments()]
    by_class = ", ".join(f"{n} {c}" for c, n in sorted(run.classes.items()))
    log(
        f"offline chain: {run.observations} adhesion estimates ({by_class or 'none'}), "
        f"{len(run.outputs)} outputs"
    )
    if run.lsq.get("no_calibration"):
        log(
            f"offline chain: {run.lsq['no_calibration']} estimates unknown for want of a "
            "calibration of their trains' sensor set (no_calibration)"
        )
    offline = {
        "observations": run.observations,
        "classes": dict(run.classes),
        "lsq": dict(run.lsq),
        **run.picture.stats,
    }
    return segments, {"offline": offline}


# --------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _begin(out: Path, scenario_sha: str, mode: str) -> Path:
    """Mark ``out`` as holding no complete run and make a fresh ``out/run.partial``."""
    (out / MARKER).unlink(missing_ok=True)
    work = out / PARTIAL
    if work.exists():
        shutil.rmtree(work)
    work.mkdir()
    started = {"started": _now(), "mode": mode, "scenario_sha256_16": scenario_sha}
    (work / "started.json").write_text(json.dumps(started, indent=1) + "\n")
    return work


def _commit(out: Path, work: Path, info: dict) -> None:
    """Move the outputs of ``work`` into ``out``, drop ``work``, write the marker last."""
    from railgrip.services.statefile import write_text_atomic

    for name in (*RESULTS, *DERIVED, *LOGS):
        if (work / name).exists():
            os.replace(work / name, out / name)
        else:
            (out / name).unlink(missing_ok=True)
    info = dict(info, files={name: _sha256(out / name) for name in RESULTS})
    shutil.rmtree(work)
    write_text_atomic(out / MARKER, json.dumps(info, indent=1) + "\n")


def _refresh_inputs(scenario: Path, out: Path, sc) -> None:
    """``out/scenario.toml`` and ``out/truth.json`` of the scenario being run."""
    dest = out / "scenario.toml"
    if not (dest.exists() and os.path.samefile(scenario, dest)):
        shutil.copyfile(scenario, dest)
    (out / "truth.json").write_text(json.dumps(truth_dict(sc), indent=1) + "\n")


def run_fleet(
    scenario: Path,
    out: Path,
    *,
    rate: float = 8.0,
    timeout_s: float = 900.0,
    listen: str | None = None,
    offline: bool = False,
    http: str | None = None,
    log=print,
) -> dict:
    """The whole run (module docstring); returns the score. ``http``: where the live view
    listens (HOST:PORT on loopback; default a free port)."""
    from railgrip.fleet.scenario import load

    if offline and listen is not None:
        raise ConfigError("--listen has no use with --offline (no router is started)")
    if offline and http is not None:
        raise ConfigError("--http has no use with --offline (no live view is started)")
    sc = load(scenario)
    check_rate(rate)
    endpoint = None if offline else listen_endpoint(listen)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} is a file; give a folder")
    out.mkdir(parents=True, exist_ok=True)
    sha = scenario_hash(scenario)
    mode = "offline" if offline else "pipeline"
    work = _begin(out, sha, mode)
    t0 = time.monotonic()
    try:
        if offline:
            _refresh_inputs(scenario, out, sc)
            segments, rows = _run_offline(sc, work, log)
        else:
            if reusable(scenario, out, sc):
                log(f"reusing the simulation in {out}")
                _refresh_inputs(scenario, out, sc)
            else:
                simulate_to_dir(scenario, out, keep_run=True)
            segments, rows = _run_pipeline(sc, out, work, endpoint, rate, timeout_s, log, http)
        wall = time.monotonic() - t0
        pipeline = {"mode": mode, "wall_s": wall, "services": rows}
        (work / "history.jsonl").touch()  # an aggregator that published nothing wrote none
        (work / "network.json").write_text(json.dumps(segments, indent=1) + "\n")
        updates, alerts = read_history(work / "history.jsonl")
        (work / "alerts.json").write_text(json.dumps(alerts, indent=1) + "\n")
        result = score_and_draw(work, sc, segments, updates, alerts, pipeline)
    except KeyboardInterrupt:
        log(f"interrupted: {out} holds no complete run now (the partial one is in {work})")
        raise
    except RailgripError:
        log(f"the run did not finish: {out} holds no complete run (its files are in {work})")
        raise
    _commit(
        out,
        work,
        {
            "format": MARKER_FORMAT,
            "completed": _now(),
            "mode": mode,
            "scenario_sha256_16": sha,
            "pipeline": pipeline,
        },
    )
    return result


# --------------------------------------------------------------------------------------
# Results: reading, checking, scoring
# --------------------------------------------------------------------------------------


def read_history(path: Path) -> tuple[list[dict], list[dict]]:
    """(segment updates, alert events) of an aggregator history file; ConfigError naming the
    line of anything that is not a JSON object."""
    updates, alerts = [], []
    if not path.exists():
        return updates, alerts
    for i, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except ValueError as exc:
            raise ConfigError(f"{path} line {i} is not JSON ({exc})") from None
        if not isinstance(rec, dict):
            raise ConfigError(f"{path} line {i} is not a JSON object")
        is_alert = str(rec.get("schema", "")).startswith("railgrip.Alert/")
        (alerts if is_alert else updates).append(rec)
    return updates, alerts


def read_network(path: Path) -> list[dict]:
    """The segments of a ``network.json``; ConfigError if it is not one."""
    try:
        segments = json.loads(path.read_text())
    except OSError as exc:
        raise ConfigError(f"{path} does not read: {exc.strerror}") from None
    except ValueError as exc:
        raise ConfigError(f"{path} is not JSON ({exc})") from None
    if not isinstance(segments, list) or not all(
        isinstance(s, dict) and all(k in s for k in SEGMENT_KEYS) for s in segments
    ):
        raise ConfigError(f"{path} is not a list of segments with {', '.join(SEGMENT_KEYS)}")
    return segments


def check_run(out: Path) -> dict:
    """The marker of the complete run in ``out``; ConfigError with the reason (one line,
    saying what to do) for a folder that holds none or whose results changed since."""
    again = f"run `railgrip fleet run SCENARIO --out {out}` again"
    if not out.is_dir():
        raise ConfigError(f"{out} is not a folder; give the --out folder of a fleet run")
    if not (out / "scenario.toml").exists():
        raise ConfigError(f"{out} is not a fleet run folder (no scenario.toml in it)")
    if (out / PARTIAL).exists():
        try:
            started = json.loads((out / PARTIAL / "started.json").read_text())["started"]
        except (OSError, ValueError, KeyError, TypeError):
            started = "?"
        raise ConfigError(
            f"{out}: the run started at {started} did not finish (interrupted or failed; its "
            f"files are in {out / PARTIAL}), so {out} holds no complete result; {again}"
        )
    marker = out / MARKER
    if not marker.exists():
        if any((out / name).exists() for name in RESULTS):
            raise ConfigError(
                f"{out}: the results there are incomplete (no {MARKER}: the run that wrote "
                f"them did not finish, or an older railgrip wrote them); {again}"
            )
        raise ConfigError(
            f"{out} holds a simulation but no run; run `railgrip fleet run "
            f"{out / 'scenario.toml'} --out {out}` first"
        )
    try:
        info = json.loads(marker.read_text())
        files = info["files"]
        ok = info.get("format") == MARKER_FORMAT and all(isinstance(files[n], str) for n in RESULTS)
    except (OSError, ValueError, KeyError, TypeError):
        ok = False
    if not ok:
        raise ConfigError(f"{marker} is damaged (not a {MARKER_FORMAT} record); {again}")

    if scenario_hash(out / "scenario.toml") != info.get("scenario_sha256_16"):
        raise ConfigError(f"{out}/scenario.toml changed after the run; {again}")
    for name in RESULTS:
        path = out / name
        if not path.exists():
            raise ConfigError(f"{path} is missing (the run wrote it); {again}")
        if _sha256(path) != files[name]:
            raise ConfigError(
                f"{path} is not what the run wrote (changed or damaged since); {again}"
            )
    return info


def score_dir(out: Path) -> dict:
    """``railgrip fleet score``: score the complete run in ``out`` again (after
    :func:`check_run`), rewriting ``score.json`` and ``network.png``."""
    from railgrip.fleet.scenario import load

    info = check_run(out)
    sc = load(out / "scenario.toml")
    segments = read_network(out / "network.json")
    updates, alerts = read_history(out / "history.jsonl")
    return score_and_draw(out, sc, segments, updates, alerts, info.get("pipeline", {}))


def score_and_draw(
    out: Path, sc, segments: list[dict], updates: list[dict], alerts: list[dict], pipeline: dict
) -> dict:
    """Score the picture, write ``out/score.json`` and draw ``out/network.png`` (each
    through a temporary file); the score."""
    from railgrip.fleet.draw import draw_network
    from railgrip.fleet.score import headline, score
    from railgrip.services.statefile import write_text_atomic

    result = score(sc, segments, alerts, updates)
    result["pipeline"] = pipeline
    write_text_atomic(out / "score.json", json.dumps(result, indent=1, default=str) + "\n")
    truth = truth_dict(sc)
    tmp = out / ".network.tmp.png"
    # the routes with their location (ELR, line, mileage) where they have one
    routes = [{"id": r.id, "length_m": r.length_m, "location": r.location} for r in sc.routes]
    draw_network(tmp, routes, segments, truth["patches"], headline(result), trains=truth["trains"])
    os.replace(tmp, out / "network.png")
    return result


def summary(out: Path, result: dict) -> str:
    """What ``fleet run``, ``fleet score`` and ``demo`` print: the picture as a table of
    runs of one class (with the ELR mileage of routes that have a location in the run's
    scenario), the score in sentences, and where the files are."""
    from railgrip.fleet.scenario import load
    from railgrip.fleet.score import describe

    segments = [s for s in read_network(out / "network.json") if s["class"] != "unknown"]
    locations = {r.id: r.location for r in load(out / "scenario.toml").routes if r.location}
    table = network_table(segments, locations) if segments else "no segment was observed"
    lines = [table, ""]
    lines += describe(result)
    lines += [
        "",
        f"picture: {(out / 'network.png').resolve()}",
        f"outputs: network.json, alerts.json, history.jsonl, score.json in {out.resolve()}",
    ]
    return "\n".join(lines)


def network_table(segments: list[dict], locations: dict | None = None) -> str:
    """Contiguous runs of one class per route, as a table; with ``locations`` (route ->
    :class:`railgrip.location.RouteLocation`) for any of the routes, a MILEAGE column: the
    run's ELR, line and miles and chains (lower mileage first), ``-`` for a route without."""
    locations = locations or {}
    rows = [("ROUTE", "FROM_M", "TO_M", "CLASS", "MU", "CONF", "PASSES", "TRAINS")]
    runs: list[list] = []
    for s in segments:
        if (
            runs
            and runs[-1][0] == s["route"]
            and runs[-1][3] == s["class"]
            and (abs(runs[-1][2] - s["from_m"]) < 1e-6)
        ):
            r = runs[-1]
            r[2] = s["to_m"]
            r[4].append(s["mu_estimate"])
            r[5].append(s["confidence"])
            r[6] = max(r[6], s["n_passes"])
            r[7] |= set(s["trains"])
        else:
            runs.append(
                [
                    s["route"],
                    s["from_m"],
                    s["to_m"],
                    s["class"],
                    [s["mu_estimate"]],
                    [s["confidence"]],
                    s["n_passes"],
                    set(s["trains"]),
                ]
            )
    for r in runs:
        mus = [m for m in r[4] if m is not None]
        mu = f"{sum(mus) / len(mus):.2f}" if mus else "-"
        conf = f"{sum(r[5]) / len(r[5]):.2f}"
        rows.append(
            (r[0], f"{r[1]:.0f}", f"{r[2]:.0f}", r[3], mu, conf, str(r[6]), ",".join(sorted(r[7])))
        )
    if any(r[0] in locations for r in runs):
        spans = [locations[r[0]].span(r[1], r[2]) if r[0] in locations else "-" for r in runs]
        rows = [(*x[:3], m, *x[3:]) for x, m in zip(rows, ["MILEAGE", *spans], strict=True)]
    w = [max(len(x[i]) for x in rows) for i in range(len(rows[0]))]
    return "\n".join(
        "  ".join(v.ljust(k) for v, k in zip(x, w, strict=True)).rstrip() for x in rows
    )


def check_rate(rate: float) -> float:
    if not rate > 0:
        raise ConfigError(f"--rate must be > 0, got {rate}")
    return rate
