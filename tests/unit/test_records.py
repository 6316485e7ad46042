"""The vocabularies of railgrip.records and everything that must agree with them: the
classifier's calibration, the network picture, the Polach tables, the schemas' enums, the
picture's colours; and that no other module spells out a list of levels or classes."""

from __future__ import annotations

import ast
import copy
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from railgrip import records
from railgrip.errors import ConfigError, MessageError
from railgrip.estimation.classify import DEFAULT_PATH, Classifier
from railgrip.fleet import draw
from railgrip.fleet.network import NetworkPicture
from railgrip.physics.params import POLACH, level_index
from railgrip.records import (
    ADHESION_CLASSES,
    ALERT_KINDS,
    CLASSIFIER_CLASSES,
    LEVEL_CLASS,
    LEVELS,
    LOW_CLASSES,
    UNKNOWN,
    AdhesionEstimate,
    CreepEstimate,
    SensorFrame,
    TruthFrame,
)
from railgrip.resources import folder

ROOT = Path(__file__).parents[2]


def test_vocabularies_fit_together():
    assert LEVELS == ("dry", "wet", "low", "vlow")
    assert ADHESION_CLASSES == ("good", "low", "vlow", "unknown")
    assert ADHESION_CLASSES == (*CLASSIFIER_CLASSES, UNKNOWN)
    assert set(LOW_CLASSES) < set(CLASSIFIER_CLASSES)
    assert tuple(LEVEL_CLASS) == LEVELS
    assert set(LEVEL_CLASS.values()) == set(CLASSIFIER_CLASSES)
    assert {lv for lv, c in LEVEL_CLASS.items() if c in LOW_CLASSES} == {"low", "vlow"}
    assert ALERT_KINDS == ("raised", "updated", "cleared", "merged")


def test_polach_tables_and_level_indices_follow_levels():
    assert tuple(POLACH) == LEVELS
    # Table 1's mu0 falls with the level, in the vocabulary's order
    mu0 = [POLACH[lv].mu0 for lv in LEVELS]
    assert mu0 == sorted(mu0, reverse=True) and mu0[0] == 0.55 and mu0[-1] == 0.03
    assert [level_index(lv) for lv in LEVELS] == list(range(len(LEVELS)))


def truth(level) -> TruthFrame:
    n = len(level)
    z = np.zeros((n, 4))
    return TruthFrame(
        fleet="f",
        train="t",
        seq=0,
        t0_ns=0,
        rate_hz=100.0,
        route="r",
        direction=1,
        chainage_m=np.arange(n, dtype=float),
        speed_mps=np.ones(n),
        chainage_true_m=np.zeros(n),
        force_y_N=z,
        moment_z_Nm=z,
        level=level,
        mu=z,
        d_m=z,
    )


def test_truth_levels_are_indices_into_levels():
    top = len(LEVELS) - 1
    assert truth(np.full((2, 4), top)).level.max() == top
    with pytest.raises(MessageError) as info:
        truth(np.full((2, 4), top + 1))
    assert info.value.reason == "bad_value"


def test_shipped_classifier_has_the_classifier_classes():
    for fs in ("with_track", "without_track"):
        clf = Classifier.load(DEFAULT_PATH, feature_set=fs)
        assert set(clf.models) == set(CLASSIFIER_CLASSES)
    cal = json.loads(Path(DEFAULT_PATH).read_text())
    bad = copy.deepcopy(cal)
    classes = bad["sets"]["with_track"]["classes"]
    classes["wet"] = classes["good"]
    with pytest.raises(ConfigError, match="has classes"):
        Classifier(bad, feature_set="with_track")


def test_network_takes_every_class_and_no_other():
    def estimate(cls: str, mu) -> AdhesionEstimate:
        return AdhesionEstimate(
            fleet="f",
            train="t",
            seq=0,
            route="r",
            direction=1,
            t_ns=10**9,
            window_s=5.0,
            from_m=0.0,
            to_m=100.0,
            speed_mps=30.0,
            adhesion_class=cls,
            mu_estimate=mu,
            confidence=0.9,
            features={},
        )

    for cls in ADHESION_CLASSES:
        pic = NetworkPicture({"r": 500.0})
        pic.observe(estimate(cls, None if cls == UNKNOWN else 0.1))
        assert pic.stats["unknown" if cls == UNKNOWN else "informative"] == 1
    with pytest.raises(MessageError):
        estimate("wet", 0.1)


@pytest.mark.parametrize("name", ["AdhesionEstimate", "NetworkSegment", "Alert"])
def test_schema_enums_are_the_vocabularies(name):
    props = json.loads((folder("schemas") / f"{name}.json").read_text())["properties"]
    if name == "Alert":  # an alert's severity is a low class; its events are ALERT_KINDS
        assert props["severity"]["enum"] == list(LOW_CLASSES) == ["low", "vlow"]
        assert props["kind"]["enum"] == list(ALERT_KINDS)
        assert "class" not in props
    else:
        assert props["class"]["enum"] == list(ADHESION_CLASSES)


def test_picture_colours_cover_the_vocabularies():
    assert tuple(draw.COLOURS) == ADHESION_CLASSES
    assert set(draw.PATCH_COLOURS) == set(LEVELS)
    assert draw.PATCH_COLOURS["vlow"] == draw.COLOURS["vlow"] != draw.COLOURS["good"]


#: the name sets a copy of a vocabulary would spell out
VOCABULARY_SETS = [set(v) for v in (LEVELS, ADHESION_CLASSES, CLASSIFIER_CLASSES, LOW_CLASSES)]


def vocabulary_literals(source: str) -> list[int]:
    """Lines of the tuples, lists, sets and dict keys of string constants in ``source`` that
    spell out one of the vocabularies (a selection such as ``("dry", "low")`` is not one)."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Tuple | ast.List | ast.Set):
            items = node.elts
        elif isinstance(node, ast.Dict):
            items = [k for k in node.keys if k is not None]
        else:
            continue
        if all(isinstance(e, ast.Constant) and isinstance(e.value, str) for e in items):
            if {e.value for e in items} in VOCABULARY_SETS:
                found.append(node.lineno)
    return found


def test_the_literal_scan_finds_a_copy():
    source = (
        'A = ("low", "vlow")\nB = {"good": 1, "low": 2, "vlow": 3}\nC = ("dry", "low")\n'
        'D = ["dry", "wet", "low", "vlow", "x"]\nE = {"unknown", "vlow", "good", "low"}\n'
    )
    assert vocabulary_literals(source) == [1, 2, 5]


def test_no_second_definition_of_the_vocabularies():
    sources = [
        p
        for folder in ("railgrip", "services", "bench")
        for p in sorted((ROOT / folder).rglob("*.py"))
        if p != Path(records.__file__)
    ]
    hits = [
        f"{p.relative_to(ROOT)}:{line}"
        for p in sources
        for line in vocabulary_literals(p.read_text())
    ]
    assert len(sources) > 50 and hits == []


def test_creep_estimate_of_a_frame_carries_the_header_over():
    n = 3
    frame = SensorFrame(
        fleet="f",
        train="t",
        seq=7,
        t0_ns=123,
        rate_hz=100.0,
        route="r",
        direction=-1,
        chainage_m=[5.0, 4.5, 4.0],
        speed_mps=[50.0] * n,
        origin_ns=99,
        y=np.zeros((n, 14)),
        vehicle="mk3",
    )
    x = np.arange(n * 18, dtype=float).reshape(n, 18)
    est = CreepEstimate.of(frame, x, seq=2)
    assert (est.seq, est.sensor_seq, est.t0_ns, est.origin_ns) == (2, 7, 123, 99)
    assert (est.fleet, est.train, est.route, est.direction, est.rate_hz) == (
        "f",
        "t",
        "r",
        -1,
        100.0,
    )
    assert est.chainage_m is frame.chainage_m and np.array_equal(est.x, x)
    assert est.sensors == frame.sensors == "ideal"
    assert set(frame.header()) | {"seq"} == {
        f.name
        for f in dataclasses.fields(CreepEstimate)
        if f.name not in ("x", "sensor_seq", "sensors")
    }
