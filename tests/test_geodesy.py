"""Map frame (ENU at a datum) and UTM, through pyproj."""

import numpy as np

from slam.geodesy import Datum, LocalFrame


def test_enu_round_trip_and_axes():
    frame = LocalFrame(Datum(41.185, -8.706, 10.0))
    assert np.allclose(frame.to_map(41.185, -8.706, 10.0), 0.0, atol=1e-6)
    north = frame.to_map(41.185 + 1e-3, -8.706, 10.0)  # ~111 m north
    east = frame.to_map(41.185, -8.706 + 1e-3, 10.0)
    assert abs(north[1] - 111.05) < 0.5 and abs(north[0]) < 1e-3
    assert abs(east[0] - 83.9) < 0.5 and abs(east[1]) < 0.01
    point = np.array([123.4, -56.7, 3.2])
    assert np.allclose(frame.to_map(*frame.to_wgs84(point)), point, atol=1e-6)


def test_utm_zone_and_coordinates():
    frame = LocalFrame(Datum(41.185, -8.706, 0.0))
    utm = frame.to_utm(np.zeros(3))
    assert utm["epsg"] == 32629 and utm["zone"] == "29N"
    moved = frame.to_utm(np.array([100.0, 0.0, 0.0]))
    # Grid east is within a degree of true east this close to the zone's meridian.
    assert abs((moved["easting"] - utm["easting"]) - 100.0) < 0.5
