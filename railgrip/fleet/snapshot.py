"""Save and restore a :class:`railgrip.fleet.network.NetworkPicture` as JSON.

The snapshot holds everything the picture needs to continue after a restart: its settings and
routes, the counters, every observed segment (its passes, fused state, last published state and
alert flag) and each route's alerts (the active ones as of their last event, and the next alert
number). It does not hold the fleet (given again on restore) or the ``seq`` of the published
streams, which a restored picture starts at 0. The log of alert events is the aggregator's
history, not the picture's.

Layout (format ``railgrip.NetworkPicture/3``)::

    {"format": ..., "config": {FusionConfig fields; core_m inf as "inf"},
     "routes": {id: length_m}, "stats": {...},
     "segments": {route: {"<k>": {"passes": [[train, t_first, t_last, n, A, V_good, V_low,
                                              V_vlow, sum wq mu, sum wq, lo, hi, u], ...],
                                  "n_passes", "trains", "last_update_s", "pub", "fused",
                                  "alerting"}}},
     "alerts": {route: {"next": n, "active": [[alert_id, segments, severity, from_m, to_m,
                                               confidence, raised_s, raised_wall_ns, trains,
                                               n_passes, last_pass_s, {train: pass start},
                                               last_kind, last_t_s, last_wall_ns], ...]}}}

:func:`to_json` is ``json.dumps(to_dict(pic), separators=(",", ":"), allow_nan=False)``, but
encodes again only the segments an observation touched since its last call (each segment keeps
its entry's text until then, each pass until it changes): ~15 us per segment touched, ~5 ms for
what 100 trains touch in 2 s, plus 0.3-2 ms to join the kept text of ~900 observed segments
(1 MB), on one core of the 2-core build machine.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict

from railgrip.errors import ConfigError
from railgrip.fleet.alerts import RouteAlerts
from railgrip.fleet.network import FusionConfig, NetworkPicture, ObservationError, _Pass, _Seg
from railgrip.records import ADHESION_CLASSES

__all__ = ["FORMAT", "from_dict", "to_dict", "to_json"]

FORMAT = "railgrip.NetworkPicture/3"
#: the format before each pass counted its train's unknown windows (``u``): read with u = 0,
#: the doubt such a pass would have carried not known, so that an aggregator's picture
#: survives the upgrade
OLDER_FORMAT = "railgrip.NetworkPicture/2"
#: the snapshot's JSON text: compact, no NaN / Infinity
_COMPACT = json.JSONEncoder(allow_nan=False, separators=(",", ":"))


def _head(pic: NetworkPicture) -> dict:
    """The snapshot's keys before "segments": format, config, routes, stats."""
    cfg = asdict(pic.config)
    if cfg["core_m"] is not None and math.isinf(cfg["core_m"]):
        cfg["core_m"] = "inf"
    return {"format": FORMAT, "config": cfg, "routes": dict(pic.routes), "stats": dict(pic.stats)}


def _seg_rest(s: _Seg) -> dict:
    """A segment's entry after "passes"."""
    return {
        "n_passes": s.n_passes,
        "trains": list(s.trains),
        "last_update_s": s.last_update_s,
        "pub": list(s.pub),
        "fused": [s.cls, s.mu, s.conf],
        "alerting": s.alerting,
    }


def _alerts(pic: NetworkPicture) -> dict:
    return {r: book.to_dict() for r, book in pic._alerts.items()}


def to_dict(pic: NetworkPicture) -> dict:
    """The snapshot of a picture (module docstring), JSON-serialisable."""
    doc = _head(pic)
    doc["segments"] = {
        r: {
            str(k): {"passes": [p.to_list() for p in s.passes], **_seg_rest(s)}
            for k, s in enumerate(lst)
            if s is not None
        }
        for r, lst in pic._segs.items()
    }
    doc["alerts"] = _alerts(pic)
    return doc


def _passes_json(passes: list[_Pass]) -> str:
    """The JSON text of a segment's passes (without brackets), each pass's kept until the
    pass changes."""
    out = []
    for p in passes:
        if p.enc is None:
            p.enc = _COMPACT.encode(p.to_list())
        out.append(p.enc)
    return ",".join(out)


def to_json(pic: NetworkPicture) -> str:
    """:func:`to_dict` as compact JSON text, re-encoding only what changed (module docstring)."""
    enc = _COMPACT.encode
    routes = []
    for r, lst in pic._segs.items():
        items = []
        for k, s in enumerate(lst):
            if s is None:
                continue
            if s.enc is None:
                s.enc = f'"{k}":{{"passes":[{_passes_json(s.passes)}],{enc(_seg_rest(s))[1:]}'
            items.append(s.enc)
        routes.append(enc(r) + ":{" + ",".join(items) + "}")
    head = enc(_head(pic))  # {"format": ..., "stats": {...}}
    segments = ",".join(routes)
    return f'{head[:-1]},"segments":{{{segments}}},"alerts":{enc(_alerts(pic))}}}'


def _from_older(d: dict) -> dict:
    """An :data:`OLDER_FORMAT` snapshot in this format: every pass's ``u`` 0 (a copy)."""
    out = dict(d, format=FORMAT)
    try:
        out["segments"] = {
            r: {k: dict(sd, passes=[[*v, 0] for v in sd["passes"]]) for k, sd in segs.items()}
            for r, segs in d["segments"].items()
        }
    except (KeyError, TypeError, AttributeError) as exc:
        raise ConfigError(f"network picture snapshot is damaged: {exc!r}") from None
    return out


def from_dict(d: dict, *, fleet: str = "default") -> NetworkPicture:
    """The picture of a snapshot, publishing as ``fleet``; ConfigError if ``d`` is not a
    snapshot of this format (or :data:`OLDER_FORMAT`) or is damaged."""
    if isinstance(d, dict) and d.get("format") == OLDER_FORMAT:
        d = _from_older(d)
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        got = d.get("format") if isinstance(d, dict) else type(d).__name__
        raise ConfigError(
            f"not a network picture snapshot (format {got!r}, expected {FORMAT!r}); "
            "delete the snapshot file to start from an empty picture"
        )
    try:
        cfg = dict(d["config"])
        if cfg.get("core_m") == "inf":
            cfg["core_m"] = math.inf
        pic = NetworkPicture(d["routes"], fleet=fleet, config=FusionConfig(**cfg))
        pic.stats.update(d["stats"])
        for r, segs in d["segments"].items():
            pic._route_length(r)
            for ks, sd in segs.items():
                k = int(ks)
                s = _Seg()
                s.passes = [_Pass.from_list(v) for v in sd["passes"]]
                s.n_passes = int(sd["n_passes"])
                s.trains = [str(x) for x in sd["trains"]]
                s.last_update_s = sd["last_update_s"]
                s.pub = tuple(sd["pub"])
                s.alerting = bool(sd["alerting"])
                s.cls, s.mu, s.conf = sd["fused"]
                if s.cls not in ADHESION_CLASSES or not 0 <= k < pic._nseg[r]:
                    raise ValueError(f"segment {r}/{k}: bad class {s.cls!r} or index")
                pic._segs[r][k] = s
        for r, book in d["alerts"].items():
            pic._route_length(r)
            pic._alerts[r] = RouteAlerts.from_dict(r, book)
        for r, lst in pic._segs.items():
            owner = pic._alerts[r].owner
            alerting = {k for k, s in enumerate(lst) if s is not None and s.alerting}
            if alerting != set(owner):
                raise ValueError(
                    f"route {r}: alerting segments {sorted(alerting)} are not "
                    f"those its alerts hold, {sorted(owner)}"
                )
    except (KeyError, TypeError, ValueError, IndexError, ObservationError) as exc:
        raise ConfigError(f"network picture snapshot is damaged: {exc!r}") from None
    return pic
