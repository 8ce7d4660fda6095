"""The depth sounder, added through the sensor recipe (docs/architecture.md): its soundings
travel the generated wire schema, attach to the keyframe at their capture time and are served,
placed on the smoothed trajectory, with the map's trajectory."""

import numpy as np

from frontends.sim.simulator import SimulatedRun
from slam.estimator import Estimator
from slam.evaluation import interpolate_poses, reframe
from slam.sensors import kind_named
from slam.sensors.depth import DepthSounding
from slam.validation import UNKNOWN_FRAME
from tests.factories import scenario, simulate, truth_frame, vessel
from transport.service.views import map_snapshot
from transport.tools.replay import run_recording
from transport.wire.recording import write_measurements
from transport.wire.schema import SchemaError, decode_input, encode, from_measurement, key_for

TRANSDUCER = "base_link"


def _seabed(east: np.ndarray) -> np.ndarray:
    """A sloping bottom: 8 m deep at the datum, 5 cm deeper per metre east."""
    return 8.0 + 0.05 * east


def _with_soundings(run: SimulatedRun, rate: float = 2.0) -> tuple[list, list[DepthSounding]]:
    """The run's measurements with soundings of the truth bottom below base_link merged in
    capture order (depth = waterline-to-bottom; base_link sits at the waterline)."""
    stamps = np.arange(run.truth_times[0] + 0.25, run.truth_times[-1], 1.0 / rate)
    positions, _ = interpolate_poses(np.asarray(run.truth_times), run.truth_poses, stamps)
    soundings = [
        DepthSounding(float(t), TRANSDUCER, float(_seabed(p[0]) + p[2]), 0.05)
        for t, p in zip(stamps, positions, strict=True)
    ]
    merged = sorted([*run.measurements, *soundings], key=lambda m: m.stamp)
    return merged, soundings


def test_sounding_travels_the_generated_wire_schema():
    sounding = DepthSounding(1.76e9, TRANSDUCER, 12.5, 0.1)
    message = from_measurement(sounding)
    assert key_for(message) == "sensors/depth" == kind_named("depth").key
    decoded = decode_input(encode(message))
    assert decoded.schema_ == "asv.depth/1" and decoded.depth_m == 12.5
    try:
        decode_input(encode(message).replace("12.5", "-3.0"))
    except SchemaError as error:
        assert error.field == "depth_m"
    else:
        raise AssertionError("a negative depth was accepted")


def test_unknown_transducer_frame_is_refused():
    estimator = Estimator(vessel())
    decision = estimator.add(DepthSounding(1.76e9, "hull_transducer", 10.0))
    assert not decision.accepted and decision.reason == UNKNOWN_FRAME
    assert decision.key == "sensors/depth"


def test_soundings_lie_on_the_bottom_below_the_smoothed_track(tmp_path):
    run = simulate(scenario(legs=scenario().legs[:3]))
    merged, soundings = _with_soundings(run)
    path = tmp_path / "recording.jsonl"
    write_measurements(path, "nautilus", merged)  # through the wire schema and back
    estimator = run_recording(path, vessel()).estimator
    layer = map_snapshot(estimator, include_trajectory=True)["soundings"]
    used = estimator.ledger.counts["depth_used"]
    assert used == len(layer) >= len(soundings) - 4  # some before the start
    keyframes = estimator.keyframe_stamps
    for entry in layer:
        assert keyframes[entry["keyframe"]] <= entry["stamp"] + 1e-6
        assert entry["keyframe"] == len(keyframes) - 1 or keyframes[entry["keyframe"] + 1] > (
            entry["stamp"] - 1e-6
        )
    bottom = reframe(
        np.array([entry["bottom"] for entry in layer]), estimator.local_frame, truth_frame(run)
    )
    # On the bottom: the sloping seabed's depth at each sounding's place, to the track's error.
    assert np.sqrt(np.mean((-bottom[:, 2] - _seabed(bottom[:, 0])) ** 2)) < 0.3
    # And under the vessel: horizontally where the truth was at the sounding's stamp.
    truth, _ = interpolate_poses(
        np.asarray(run.truth_times), run.truth_poses, np.array([e["stamp"] for e in layer])
    )
    assert np.sqrt(np.mean(np.sum((bottom[:, :2] - truth[:, :2]) ** 2, axis=1))) < 0.5
