"""AIS in the map (slam.sensors.ais): stations placed and predicted in the map frame, matched to
the camera's vessel tracks so a detected vessel carries its identity, a wrong transmitter
flagged, and stations no sensor saw still served as obstacles."""

import dataclasses
import math
import pickle

import numpy as np
import pytest

from frontends.sim.scenario import AisSim, AisTransponder, Scenario, WorldObject
from frontends.sim.scoring import identity_samples
from frontends.sim.simulator import Simulator
from slam.config import DatumConfig, SlamConfig
from slam.estimator import Estimator
from slam.geodesy import Datum, LocalFrame
from slam.live import MOVED, LiveMap, MapSender, snapshot_of
from slam.measurements import FeatureArray
from slam.sensors.ais import OWN_SHIP, AisReport, AisTargets
from tests.factories import errors, estimate, gps_lost_at, scenario, simulate, vessel
from transport.service.views import map_snapshot, obstacles
from transport.tools.simulate import load_scenario

DATUM = LocalFrame(Datum(54.0, 10.0, 0.0))
T0 = 1.8e9


def _at(east: float, north: float) -> tuple[float, float]:
    lat, lon, _ = DATUM.to_wgs84(np.array([east, north, 0.0]))
    return lat, lon


def _position_report(stamp=T0, east=0.0, north=0.0, **fields) -> AisReport:
    lat, lon = _at(east, north)
    values = {"mmsi": 244000001, "message_type": 1, "latitude_deg": lat, "longitude_deg": lon}
    values |= {"fix_stamp": stamp, "position_accuracy_high": True}
    return AisReport(stamp=stamp, **(values | fields))


def test_a_station_is_placed_at_its_hull_centre_and_carried_along_its_course():
    targets = AisTargets(SlamConfig())
    # Heading north, antenna 15 m behind the bow of a 40 m ship (centre 5 m astern of it),
    # 1 m to starboard of the centre line; 5 m/s on course 090 (east).
    targets.take(_position_report(speed_mps=5.0, course_deg=90.0, heading_deg=0.0))
    dimensions = {"to_bow_m": 15.0, "to_stern_m": 25.0, "to_port_m": 3.0, "to_starboard_m": 1.0}
    targets.take(AisReport(stamp=T0, mmsi=244000001, message_type=5, **dimensions))
    (now,) = targets.placed(DATUM, T0)
    assert np.allclose(now.antenna[:2], [0, 0], atol=1e-6)
    assert np.allclose(now.position[:2], [-1.0, -5.0], atol=1e-6)  # 5 m astern, 1 m to port
    (later,) = targets.placed(DATUM, T0 + 4.0)
    assert np.allclose(later.position[:2], [19.0, -5.0], atol=1e-6)
    assert later.covariance[0, 0] > now.covariance[0, 0]  # a prediction knows less
    assert not targets.placed(DATUM, T0 + SlamConfig().ais.target_timeout + 1)  # timed out


def test_a_station_at_rest_and_an_aid_stay_where_they_reported():
    targets = AisTargets(SlamConfig())
    targets.take(_position_report(mmsi=211000001, navigation_status=5, speed_mps=0.0))
    aid = _position_report(mmsi=992110001, message_type=21, east=30.0, aid_type=22)
    targets.take(aid)
    moored, buoy = targets.placed(DATUM, T0 + 170.0)
    assert np.allclose(moored.position[:2], [0, 0], atol=1e-6)
    assert math.sqrt(moored.covariance[0, 0]) < 10.0  # a moored boat's spread does not grow
    assert np.allclose(buoy.position[:2], [30, 0], atol=1e-6) and not buoy.velocity.any()


def test_a_late_report_of_an_older_fix_does_not_move_the_station_back():
    targets = AisTargets(SlamConfig())
    targets.take(_position_report(stamp=T0 + 10, east=20.0))
    # Heard at T0 + 12, fixed at T0 + 4: older than the fix already heard.
    targets.take(dataclasses.replace(_position_report(stamp=T0 + 4), stamp=T0 + 12))
    (placed,) = targets.placed(DATUM, T0 + 12)
    assert np.allclose(placed.antenna[:2], [20, 0], atol=1e-6)


def test_stations_long_unheard_are_forgotten():
    targets = AisTargets(SlamConfig())
    timeout = SlamConfig().ais.target_timeout
    for mmsi in range(1, 201):  # a port's worth, each heard once, a second apart
        targets.take(_position_report(stamp=T0 + mmsi, mmsi=mmsi))
    late = T0 + 200 + 2 * timeout
    for mmsi in range(1001, 1201):  # as many again, much later
        targets.take(AisReport(stamp=late + mmsi, mmsi=mmsi, message_type=5, name="LATER"))
    assert len(targets.targets) <= 250 and all(mmsi > 1000 for mmsi in list(targets.targets)[-50:])
    assert 1200 in targets.targets  # heard (static data only) and kept


def test_the_estimator_refuses_its_own_mmsi_and_a_position_report_without_one():
    config = vessel().model_copy(deep=True)
    config.ais.own_mmsi = 244000009
    estimator = Estimator(config)
    own = estimator.add(_position_report(mmsi=244000009))
    assert not own.accepted and own.reason == OWN_SHIP and own.key == "sensors/ais"
    blank = AisReport(stamp=T0, mmsi=244000001, message_type=1)
    assert estimator.add(blank).reason == "no_position"


@pytest.fixture(scope="module")
def harbor_ais():
    """The AIS harbor run through the estimator, with the live map the daemon would build from
    its snapshots beside it; identities sampled once a second."""
    config = vessel("sense")
    run = Simulator(load_scenario("harbor-ais"), config).run()
    estimator, live, sender = Estimator(config), LiveMap(config), MapSender()
    samples, next_sample = [], run.scenario.start_time + 1.0
    for measurement, arrival in zip(run.measurements, run.arrivals, strict=True):
        estimator.add(measurement, received_at=arrival)
        live.admit(measurement, received_at=arrival)
        if isinstance(measurement, FeatureArray) and estimator.now >= next_sample:
            next_sample += 1.0
            live.update(pickle.loads(pickle.dumps(snapshot_of(estimator, sender))))
            if estimator.local_frame is not None:
                samples += identity_samples(estimator, run)
    live.update(pickle.loads(pickle.dumps(snapshot_of(estimator, sender))))
    return run, estimator, live, samples


def _who(entries: list[dict]) -> list[tuple]:
    return [(e["id"], e.get("mmsi"), e["sources"], e.get("ais"), e.get("position_suspect"))
            for e in entries]  # fmt: skip


def test_detected_vessels_carry_their_mmsi_while_they_transmit(harbor_ais):
    _, _, _, samples = harbor_ais
    transmitting = [s for s in samples if s.expected is not None]
    right = sum(s.got == s.expected for s in transmitting)
    assert len(transmitting) > 150 and right >= 0.95 * len(transmitting)
    silent = [s for s in samples if s.expected is None]  # no AIS, or a wrong position
    assert len(silent) > 150 and sum(s.got is None for s in silent) >= 0.95 * len(silent)
    # The ship leaves the camera's view and comes back as another track: the same MMSI.
    ship = [s for s in transmitting if s.object_id == "ship" and s.got == s.expected]
    assert len({s.landmark for s in ship}) >= 2


def test_the_wrong_transmitter_is_flagged_and_the_unseen_ship_is_an_obstacle(harbor_ais):
    _, estimator, live, _ = harbor_ais
    launch, far = 244000003, 244000004  # 50 m off; beyond the sensors
    assert launch in estimator.identities.suspect and far not in estimator.identities.suspect
    reply = obstacles(estimator, {"class": "vessel"})
    by_mmsi = {e["mmsi"]: e for e in reply["obstacles"] if e["id"] is None}
    assert by_mmsi.keys() == {launch, far}  # stations no vessel track was matched to
    assert by_mmsi[far]["sources"] == ["ais"] and by_mmsi[far]["ais"]["name"] == "OCEAN CARRIER"
    assert by_mmsi[launch]["position_suspect"] and not by_mmsi[far]["position_suspect"]
    tracked = [e for e in reply["obstacles"] if e["id"] is not None]
    named = {e["ais"]["name"] for e in tracked if e["ais"] != "none"}
    assert named == {"NORTHERN STAR", "SEA SPRITE"}
    assert all("camera_objects" in e["sources"] for e in tracked)
    # The daemon's live map, built from the estimator's snapshots, answers the same.
    served = obstacles(live, {"class": "vessel"})["obstacles"]
    assert _who(served) == _who(reply["obstacles"])
    for a, b in zip(served, reply["obstacles"], strict=True):
        assert np.allclose(a["position"], b["position"], atol=MOVED)  # changes: past 1 cm
    assert map_snapshot(live)["ais_targets"] == map_snapshot(estimator)["ais_targets"]


def _charted_buoy_run(with_aid: bool):
    """GPS lost at 30 s for the rest of the test legs; a buoy first seen after that, charted
    as an aid to navigation (type 21, its true position) when `with_aid`."""
    mark = WorldObject(id="mark", object_class="buoy", position=(-30.0, 38.0, 0.3), length=1.5,
                       width=1.5)  # fmt: skip
    aid = AisTransponder(object_id="mark", mmsi=992110007, name="WEST MARK", aid_type=24,
                         position_sigma=0.0)  # fmt: skip
    base = gps_lost_at(
        scenario(objects=[mark], detectors=Scenario.model_fields["detectors"].default_factory()),
        30.0,
    )
    if with_aid:
        base = base.model_copy(update={"ais": AisSim(transponders=[aid])})
    config = vessel().model_copy(deep=True)
    config.datum = DatumConfig(latitude_deg=base.datum[0], longitude_deg=base.datum[1])
    config.ais.aid_position_sigma = 0.5  # a surveyed mark
    run = simulate(base, config)
    return run, estimate(run, config)


def test_a_charted_aid_to_navigation_corrects_the_map_where_gps_is_lost():
    run, charted = _charted_buoy_run(with_aid=True)
    _, alone = _charted_buoy_run(with_aid=False)
    assert charted.ledger.counts["landmarks_charted"] == 1
    buoy = [e for e in map_snapshot(charted)["landmarks"] if e["class"] == "buoy"]
    assert len(buoy) == 1 and buoy[0]["ais"]["mmsi"] == 992110007 and "ais" in buoy[0]["sources"]
    # While the mark is in the camera's view (heading west past it, 50-80 s) and after.
    t0 = run.scenario.start_time

    def rms(result, start: float, end: float) -> float:
        chosen = (result.stamps > t0 + start) & (result.stamps < t0 + end)
        return float(np.sqrt(np.mean(np.sum(result.position[chosen, :2] ** 2, axis=1))))

    charted_errors, alone_errors = errors(charted, run), errors(alone, run)
    # Measured: 0.26 m against 1.63 m in view; 0.32 against 1.14 m before it (smoothed).
    assert rms(charted_errors, 50, 80) < 0.5 * rms(alone_errors, 50, 80)
    assert rms(charted_errors, 30, 120) < rms(alone_errors, 30, 120)
