"""``railgrip reproduce envelope`` (railgrip.reproduce.envelope)."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from railgrip.commands import reproduce as cmd
from railgrip.estimation.chain import operational_tuning
from railgrip.records import CLASSIFIER_CLASSES, LEVELS
from railgrip.reproduce import envelope
from railgrip.reproduce.part2 import table4_tables
from railgrip.reproduce.runs import SCALES


def test_the_station_stop_profile_stops_where_the_braking_closed_form_says():
    # 40 m/s for 20 s (800 m), braking at 0.8 m/s^2: 50 s and 40^2 / (2 0.8) = 1000 m to a
    # stand; 8 s there; away at 0.8 m/s^2 to 45 m/s: 56.25 s and 45^2 / 1.6 = 1265.625 m
    p = envelope.stop_profile(40.0, 20.0, 8.0, 45.0)
    s, v, a = p.at(np.array([10.0, 45.0, 70.0, 74.0, 78.0 + 12.5, 78.0 + 56.25 + 1.0]))
    assert v.tolist() == pytest.approx([40.0, 20.0, 0.0, 0.0, 10.0, 45.0])
    assert a.tolist() == pytest.approx([0.0, -0.8, 0.0, 0.0, 0.8, 0.0])
    assert s[2] == pytest.approx(1800.0) and s[3] == pytest.approx(1800.0)
    assert s[4] == pytest.approx(1800.0 + 0.5 * 0.8 * 12.5**2)
    assert s[5] == pytest.approx(1800.0 + 1265.625 + 45.0)
    assert p.time_at(1800.0) == pytest.approx(70.0)


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("envelope")
    args = argparse.Namespace(target="envelope", out=out, quick=True, sensors="ideal")
    assert cmd.run(args) == 0
    return out, json.loads((out / "envelope.json").read_text())


@pytest.mark.slow
def test_quick_envelope_json_layout(quick):
    out, d = quick
    assert (out / "envelope.png").stat().st_size > 10_000
    speeds = [f"{v:g}" for v in envelope.QUICK_SPEEDS]
    for key in ("curve", "curve_raw", "acceleration", "braking"):
        assert set(d["r2"][key]) == set(SCALES)
        for s in SCALES:
            assert set(d["r2"][key][s]) == set(LEVELS)
            assert all(v <= 100.0 for v in d["r2"][key][s].values())
    for key in ("constant_speed", "speed_change", "speed_change_shortfall"):
        assert list(d[key]) == speeds
    # the shortfall is constant speed less the speed change, cell by cell
    for v in speeds:
        for s in SCALES:
            for lv in LEVELS:
                gap = d["constant_speed"][v][s][lv] - d["speed_change"][v][s][lv]
                assert d["speed_change_shortfall"][v][s][lv] == pytest.approx(gap, abs=0.011)
    assert set(d["classification"]) == {
        "straight",
        "curve",
        "curve_entered",
        "braking",
        "acceleration",
    }
    for cond in d["classification"].values():
        assert set(cond) == set(CLASSIFIER_CLASSES)
        for r in cond.values():
            assert r["windows"] > 0 and 0.0 <= r["accuracy"] <= r["decided"] <= 1.0
            assert sum(r["classed"].values()) == r["windows"]
            assert sum(b["windows"] for b in r["by_scale"].values()) == r["windows"]
            # every unknown window has its reason, the classifier's decide agreeing with the
            # estimator's answer
            assert sum(r["unknown_by_reason"].values()) == r["classed"]["unknown"]
            assert "decided" not in r["unknown_by_reason"]
    assert list(d["classification_straight_by_speed"]) == speeds
    runs = d["departure"]["runs"]
    assert len(runs) == len(SCALES) * len(LEVELS)
    dist = [r["distance_m"] for r in runs if r["distance_m"] is not None]
    assert d["departure"]["max_m"] in (None, max(dist))
    assert len(d["braking_detail"]) == 1  # one seed with --quick
    # dry rail does not slide at 0.8 m/s^2 (Table 1's dry mu0 0.55 against 0.08 asked)
    assert d["braking_detail"][0]["full"]["dry"]["slide_fraction"] == 0.0


@pytest.mark.slow
def test_constant_speed_r2_is_table4s_with_the_operational_filter(quick):
    # the envelope's 20 m/s straight run is Table 4's cell for cell (same trace, noise draws
    # and filter), computed here through part2's own simulation and scoring
    _, d = quick
    t4 = table4_tables(tuning=operational_tuning(100.0), duration_s=envelope.QUICK_DURATION_S)
    for s in SCALES:
        for lv in LEVELS:
            assert d["constant_speed"]["20"][s][lv] == pytest.approx(t4["M_FF"][s][lv], abs=0.006)
