"""The whole chain in one process, without a bus: scenario -> picture, for checks and tuning.

The same steps as the services (kbf: :func:`railgrip.estimation.chain.operational_filter`;
lsq: :func:`railgrip.estimation.chain.make_estimator`; aggregator:
:class:`railgrip.fleet.network.NetworkPicture`), frame by frame in time order across
trains, straight from the fleet simulation. ``railgrip fleet run`` is the real thing over
zenoh; this is what it must agree with.
"""

from __future__ import annotations

from railgrip.estimation.adhesion import CreepFrame
from railgrip.estimation.chain import initial_state, load_classifier, make_estimator
from railgrip.estimation.chain import operational_filter as _filter
from railgrip.estimation.kbf import kbf_step
from railgrip.fleet.network import Observation, operational_picture
from railgrip.fleet.scenario import Scenario
from railgrip.fleet.simulate import simulate_fleet


def offline_picture(sc: Scenario, frame: int = 10, segment_m: float = 50.0):
    """Run the scenario through the chain; return (picture, segment-update history)."""
    tracks = sc.tracks()
    clf = load_classifier("with_track")
    f = _filter(sc.rate_hz)
    pic = operational_picture({r.id: r.length_m for r in sc.routes}, segment_m)
    est, xs = {}, {}
    history = []
    for chunk in simulate_fleet(sc, tracks):
        for c in chunk:
            tid = c.train.id
            if tid not in est:
                tr = tracks[c.train.route]
                est[tid] = make_estimator(clf, lambda route, x, tr=tr: tr.d_at(x))
                xs[tid] = initial_state(f, c.measured[0])
            n = c.measured.shape[0]
            for k in range(0, n, frame):
                sl = slice(k, min(k + frame, n))
                xs[tid], X = kbf_step(f, xs[tid], c.measured[sl])
                t0 = c.t0_s + k / sc.rate_hz
                fr = CreepFrame(t0, sc.rate_hz, c.train.route, c.train.direction, X,
                                c.chainage_tag_m[sl], c.speed_tag_mps[sl])  # fmt: skip
                r = est[tid].push(fr)
                if r is None:
                    continue
                obs = Observation(tid, r.route, r.from_m, r.to_m, r.t_s, r.adhesion_class,
                                  r.mu_estimate, float(r.confidence))  # fmt: skip
                for seg in pic.observe(obs):
                    d = pic.segment(r.route, seg).to_dict()
                    d["t_s"] = d["last_update_s"]
                    history.append(d)
    return pic, history
