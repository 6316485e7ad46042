"""Key-expression builders and parsers for the railgrip bus (layout: ``schemas/keys.md``).

::

    railgrip/<fleet>/train/<train>/sensors        SensorFrame       (put)
    railgrip/<fleet>/train/<train>/truth          TruthFrame        (put; recordings, scoring)
    railgrip/<fleet>/train/<train>/creep          CreepEstimate     (put)
    railgrip/<fleet>/train/<train>/adhesion       AdhesionEstimate  (put)
    railgrip/<fleet>/track/<route>                TrackChunk        (queryable: ?from_m=..;to_m=..)
    railgrip/<fleet>/network/<route>/<segment>    NetworkSegment    (put on change + queryable)
    railgrip/<fleet>/alert/<route>                Alert             (put)
    railgrip/<fleet>/service/<name>/<instance>    (liveliness token, no payload)
    railgrip/<fleet>/shard/<name>/...             (liveliness tokens of a sharded service)
    railgrip/<fleet>/stats/<name>/<instance>      ServiceStats      (put)

Each ``<...>`` is one key chunk: a key-safe id, 1 to 128 characters of
``A-Z a-z 0-9 _ . : + -`` (:data:`railgrip.records.ID_RE`, the rule the records' id fields
follow). The builders also accept ``"*"`` (one chunk) or ``"**"`` (any chunks) in place of an
id, to make subscription key expressions, e.g. ``sensors_key("demo", "*")``.
A malformed key or id raises :class:`railgrip.errors.MessageError` with reason ``bad_key``.
"""

from __future__ import annotations

from typing import NamedTuple

from railgrip import records as _r
from railgrip.errors import MessageError

__all__ = [
    "PREFIX",
    "TRAIN_STREAMS",
    "TrainKey",
    "adhesion_key",
    "alert_key",
    "creep_key",
    "is_truth_key",
    "liveliness_key",
    "message_type_for_key",
    "network_key",
    "parse_train_key",
    "sensors_key",
    "shard_key",
    "stats_key",
    "track_key",
    "truth_key",
]

PREFIX = "railgrip"
#: the per-train streams, in pipeline order
TRAIN_STREAMS: tuple[str, ...] = ("sensors", "truth", "creep", "adhesion")

_TRAIN_TYPES = {
    "sensors": _r.SensorFrame,
    "truth": _r.TruthFrame,
    "creep": _r.CreepEstimate,
    "adhesion": _r.AdhesionEstimate,
}
_FLEET_TYPES = {
    "track": _r.TrackChunk,
    "network": _r.NetworkSegment,
    "alert": _r.Alert,
    "stats": _r.ServiceStats,
}


def _chunk(value: object, what: str, wildcard: bool = True) -> str:
    if isinstance(value, str):
        if wildcard and value in ("*", "**"):
            return value
        if _r.ID_RE.fullmatch(value):
            return value
    raise MessageError("bad_key", f"{what} {value!r} is not {_r.ID_RULE}")


def _train(fleet: str, train: str, stream: str) -> str:
    return f"{PREFIX}/{_chunk(fleet, 'fleet')}/train/{_chunk(train, 'train')}/{stream}"


def sensors_key(fleet: str, train: str) -> str:
    """``railgrip/<fleet>/train/<train>/sensors`` (SensorFrame)."""
    return _train(fleet, train, "sensors")


def truth_key(fleet: str, train: str) -> str:
    """``railgrip/<fleet>/train/<train>/truth`` (TruthFrame)."""
    return _train(fleet, train, "truth")


def creep_key(fleet: str, train: str) -> str:
    """``railgrip/<fleet>/train/<train>/creep`` (CreepEstimate)."""
    return _train(fleet, train, "creep")


def adhesion_key(fleet: str, train: str) -> str:
    """``railgrip/<fleet>/train/<train>/adhesion`` (AdhesionEstimate)."""
    return _train(fleet, train, "adhesion")


def track_key(fleet: str, route: str) -> str:
    """``railgrip/<fleet>/track/<route>``: the track-store queryable (TrackChunk replies).

    Query with selector parameters ``from_m`` and ``to_m`` [m], e.g.
    ``railgrip/demo/track/r1?from_m=100;to_m=400``.
    """
    return f"{PREFIX}/{_chunk(fleet, 'fleet')}/track/{_chunk(route, 'route')}"


def network_key(fleet: str, route: str, segment: int | str) -> str:
    """``railgrip/<fleet>/network/<route>/<segment>`` (NetworkSegment); segment an int >= 0."""
    if isinstance(segment, str) and segment in ("*", "**"):
        seg = segment
    elif isinstance(segment, int) and not isinstance(segment, bool) and segment >= 0:
        seg = str(segment)
    else:
        raise MessageError("bad_key", f"segment {segment!r} is not an int >= 0 (or '*', '**')")
    return f"{PREFIX}/{_chunk(fleet, 'fleet')}/network/{_chunk(route, 'route')}/{seg}"


def alert_key(fleet: str, route: str) -> str:
    """``railgrip/<fleet>/alert/<route>`` (Alert)."""
    return f"{PREFIX}/{_chunk(fleet, 'fleet')}/alert/{_chunk(route, 'route')}"


def liveliness_key(fleet: str, name: str, instance: str) -> str:
    """``railgrip/<fleet>/service/<name>/<instance>``: a service's liveliness token."""
    return (
        f"{PREFIX}/{_chunk(fleet, 'fleet')}/service/"
        f"{_chunk(name, 'service name')}/{_chunk(instance, 'instance')}"
    )


def shard_key(fleet: str, name: str) -> str:
    """``railgrip/<fleet>/shard/<name>``: the prefix of a sharded service's liveliness tokens
    (``member/<index>/<incarnation>``, ``ack/<incarnation>/<incarnation>``;
    :mod:`railgrip.services.shard`)."""
    return f"{PREFIX}/{_chunk(fleet, 'fleet')}/shard/{_chunk(name, 'service name')}"


def stats_key(fleet: str, name: str, instance: str) -> str:
    """``railgrip/<fleet>/stats/<name>/<instance>`` (ServiceStats)."""
    return (
        f"{PREFIX}/{_chunk(fleet, 'fleet')}/stats/"
        f"{_chunk(name, 'service name')}/{_chunk(instance, 'instance')}"
    )


class TrainKey(NamedTuple):
    fleet: str
    train: str
    #: one of TRAIN_STREAMS
    stream: str


#: train keys already split (the services split one per message): key -> parts, cleared
#: when it reaches _PARSED_MAX (10 000 ids of a hostile burst cost one refill, no growth)
_PARSED: dict[str, TrainKey] = {}
_PARSED_MAX = 20_000


def parse_train_key(key: str) -> TrainKey:
    """Split ``railgrip/<fleet>/train/<train>/<stream>`` into its parts.

    Raises MessageError("bad_key", ...) for anything else (including wildcards). A key split
    before is answered from a table (a dict lookup in place of the checks of each part).
    """
    if type(key) is str:
        tk = _PARSED.get(key)
        if tk is not None:
            return tk
    tk = _parse_train_key(key)
    if type(key) is str:
        if len(_PARSED) >= _PARSED_MAX:
            _PARSED.clear()
        _PARSED[key] = tk
    return tk


def _parse_train_key(key: str) -> TrainKey:
    parts = key.split("/") if isinstance(key, str) else []
    if len(parts) != 5 or parts[0] != PREFIX or parts[2] != "train":
        raise MessageError(
            "bad_key", f"{key!r} is not a train key 'railgrip/<fleet>/train/<train>/<stream>'"
        )
    fleet = _chunk(parts[1], "fleet", wildcard=False)
    train = _chunk(parts[3], "train", wildcard=False)
    if parts[4] not in TRAIN_STREAMS:
        raise MessageError("bad_key", f"{key!r}: stream {parts[4]!r} is not one of {TRAIN_STREAMS}")
    return TrainKey(fleet, train, parts[4])


def message_type_for_key(key: str) -> type | None:
    """The message class published on a concrete key, or None (liveliness or not railgrip).

    Lets a generic consumer (the recorder) call ``decode(payload, expect=...)``.
    """
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != PREFIX:
        return None
    if parts[2] == "train" and len(parts) == 5:
        return _TRAIN_TYPES.get(parts[4])
    shape = {"track": 4, "network": 5, "alert": 4, "stats": 5}
    if shape.get(parts[2]) == len(parts):
        return _FLEET_TYPES[parts[2]]
    return None


def is_truth_key(key: str) -> bool:
    """True for truth channels (a ``truth`` chunk anywhere after the fleet, e.g. ``.../truth``)."""
    return "truth" in key.split("/")[2:]
