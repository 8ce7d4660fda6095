"""WGS84 <-> map (local ENU at a datum) and UTM, done by PROJ through pyproj."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import pyproj
from pyproj.aoi import AreaOfInterest
from pyproj.database import query_utm_crs_info


@dataclass(frozen=True)
class Datum:
    """Origin of the map frame: WGS84 latitude/longitude (deg) and ellipsoidal height (m)."""

    latitude_deg: float
    longitude_deg: float
    altitude_m: float = 0.0


class LocalFrame:
    """The map frame of REP-105: ENU tangent plane at `datum` (x east, y north, z up)."""

    def __init__(self, datum: Datum) -> None:
        self.datum = datum
        self._enu = pyproj.Transformer.from_pipeline(
            "+proj=pipeline +step +proj=cart +ellps=WGS84 "
            f"+step +proj=topocentric +ellps=WGS84 +lat_0={datum.latitude_deg} "
            f"+lon_0={datum.longitude_deg} +h_0={datum.altitude_m}"
        )

    def to_map(self, latitude_deg: float, longitude_deg: float, altitude_m: float) -> np.ndarray:
        e, n, u = self._enu.transform(longitude_deg, latitude_deg, altitude_m)
        return np.array([e, n, u])

    def to_wgs84(self, xyz: np.ndarray) -> tuple[float, float, float]:
        """Map point -> (latitude_deg, longitude_deg, altitude_m)."""
        lon, lat, h = self._enu.transform(xyz[0], xyz[1], xyz[2], direction="INVERSE")
        return float(lat), float(lon), float(h)

    @cached_property
    def utm_crs(self) -> pyproj.CRS:
        lon, lat = self.datum.longitude_deg, self.datum.latitude_deg
        info = query_utm_crs_info(
            datum_name="WGS 84", area_of_interest=AreaOfInterest(lon, lat, lon, lat)
        )
        return pyproj.CRS.from_epsg(int(info[0].code))

    @cached_property
    def _utm(self) -> pyproj.Transformer:
        return pyproj.Transformer.from_crs("EPSG:4326", self.utm_crs, always_xy=True)

    @cached_property
    def _utm_zone(self) -> tuple[int, str]:
        # A CRS database lookup each: far dearer than the transform itself.
        return int(self.utm_crs.to_epsg()), self.utm_crs.utm_zone

    def to_utm(self, xyz: np.ndarray) -> dict:
        """Map point -> UTM easting/northing (m) in the datum's zone, with the zone's EPSG code."""
        lat, lon, h = self.to_wgs84(xyz)
        easting, northing = self._utm.transform(lon, lat)
        epsg, zone = self._utm_zone
        return {
            "epsg": epsg,
            "zone": zone,
            "easting": float(easting),
            "northing": float(northing),
            "altitude": h,
        }
