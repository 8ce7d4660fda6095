"""NMEA 0183 -> GPS fixes: sentences grouped into epochs by their UTC time tag.

Per epoch: GGA gives position, fix quality, satellites, HDOP and the geoid separation (GGA's
altitude is above mean sea level; WGS84 ellipsoidal height = altitude + separation); GST gives the
position error's standard deviations (and its ellipse, when the receiver reports it); RMC or ZDA
give the date; VTG (else RMC) the speed and course over ground; HDT or THS the true heading of a
dual-antenna receiver or gyrocompass. Without GST the covariance falls back to HDOP x a configured
UERE. Sentences with a bad checksum or that do not parse are counted and skipped (pynmea2
verifies the checksums).

VTG, HDT and THS carry no time tag: they join the epoch of the last time-tagged sentence (RMC,
GGA or GST), which is the order receivers send them in.
"""

from __future__ import annotations

import datetime as dt
import logging
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
import pynmea2

from slam.measurements import GpsFix

log = logging.getLogger(__name__)

KNOT = 1852.0 / 3600.0  # m/s


class THS(pynmea2.TalkerSentence):
    """True heading and status (NMEA 0183 4.1), which pynmea2 does not define. Subclassing
    TalkerSentence is pynmea2's way to add a sentence type: the class registers itself."""

    fields = (
        ("Heading", "heading", float),
        ("Mode indicator", "mode"),  # A autonomous, E estimated, M manual, S simulator, V invalid
    )


@dataclass
class _Epoch:
    time: dt.time
    gga: pynmea2.GGA | None = None
    gst: pynmea2.GST | None = None
    heading_deg: float | None = None
    speed_mps: float | None = None
    course_deg: float | None = None
    ground_from_vtg: bool = False


@dataclass
class NmeaAssembler:
    """Feed lines in the order the receiver sent them; complete epochs come out as GpsFix."""

    frame_id: str = "gps_antenna"
    uere: float = 3.0  # m, user equivalent range error for the HDOP fallback
    counts: Counter = field(default_factory=Counter)
    sources: Counter = field(default_factory=Counter)  # covariance from "gst" or "hdop"
    _date: dt.date | None = None
    _epoch: _Epoch | None = None

    def feed(self, line: str) -> list[GpsFix]:
        line = line.strip()
        if not line or line.startswith("#"):
            return []
        try:
            sentence = pynmea2.parse(line, check=True)
        except pynmea2.ChecksumError:
            self.counts["bad_checksum"] += 1
            return []
        except pynmea2.ParseError:
            self.counts["unparsable"] += 1
            return []
        self.counts[sentence.sentence_type] += 1
        return self._take(sentence)

    def flush(self) -> list[GpsFix]:
        fixes = self._emit(self._epoch)
        self._epoch = None
        return fixes

    def _take(self, sentence) -> list[GpsFix]:
        if isinstance(sentence, pynmea2.RMC) and sentence.datestamp:
            self._date = sentence.datestamp
        elif isinstance(sentence, pynmea2.ZDA) and sentence.year:
            self._date = dt.date(int(sentence.year), int(sentence.month), int(sentence.day))
        if isinstance(sentence, (pynmea2.VTG, pynmea2.HDT, THS)):
            if self._epoch is not None:
                self._take_untimed(sentence, self._epoch)
            return []
        stamp = getattr(sentence, "timestamp", None)
        if not isinstance(sentence, (pynmea2.GGA, pynmea2.GST, pynmea2.RMC)) or stamp is None:
            return []
        fixes = []
        if self._epoch is not None and self._epoch.time != stamp:
            fixes = self.flush()
        if self._epoch is None:
            self._epoch = _Epoch(stamp)
        if isinstance(sentence, pynmea2.GGA):
            self._epoch.gga = sentence
        elif isinstance(sentence, pynmea2.GST):
            self._epoch.gst = sentence
        elif sentence.status == "A" and not self._epoch.ground_from_vtg:
            self._set_ground(self._epoch, sentence.spd_over_grnd, sentence.true_course)
        return fixes

    def _take_untimed(self, sentence, epoch: _Epoch) -> None:
        if isinstance(sentence, pynmea2.VTG):
            if getattr(sentence, "faa_mode", None) == "N":  # NMEA 2.3+: not valid
                self.counts["ground_invalid"] += 1
                return
            self._set_ground(epoch, sentence.spd_over_grnd_kts, sentence.true_track)
            epoch.ground_from_vtg = True
        elif isinstance(sentence, THS) and sentence.mode != "A":
            self.counts["heading_invalid"] += 1
        elif sentence.heading not in (None, ""):
            epoch.heading_deg = float(sentence.heading) % 360.0

    def _set_ground(self, epoch: _Epoch, knots, course) -> None:
        if knots in (None, ""):
            return
        epoch.speed_mps = float(knots) * KNOT
        epoch.course_deg = None if course in (None, "") else float(course) % 360.0

    def _emit(self, epoch: _Epoch | None) -> list[GpsFix]:
        if epoch is None or epoch.gga is None:
            return []
        gga = epoch.gga
        quality = int(gga.gps_qual or 0)
        if quality == 0 or gga.latitude is None or not gga.lat:
            self.counts["no_fix"] += 1
            return []
        if self._date is None:
            self.counts["no_date"] += 1
            return []
        when = dt.datetime.combine(self._date, epoch.time)
        if when.tzinfo is None:
            when = when.replace(tzinfo=dt.UTC)
        height = float(gga.altitude or 0.0) + float(gga.geo_sep or 0.0)
        covariance = self._covariance(epoch)
        self.counts["fixes"] += 1
        return [
            GpsFix(
                when.timestamp(),
                self.frame_id,
                float(gga.latitude),
                float(gga.longitude),
                height,
                covariance,
                quality,
                int(gga.num_sats or 0),
                heading_deg=epoch.heading_deg,
                speed_mps=epoch.speed_mps,
                course_deg=epoch.course_deg,
            )
        ]

    def _covariance(self, epoch: _Epoch) -> np.ndarray:
        gst = epoch.gst
        if gst is not None and gst.std_dev_latitude and gst.std_dev_longitude:
            self.sources["gst"] += 1
            east, north = float(gst.std_dev_longitude), float(gst.std_dev_latitude)
            up = float(gst.std_dev_altitude or 1.5 * max(east, north))
            horizontal = np.diag([east**2, north**2])
            if gst.std_dev_major and gst.std_dev_minor and gst.orientation is not None:
                # The error ellipse, its major axis `orientation` degrees from true north.
                angle = np.radians(90.0 - float(gst.orientation))
                axes = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
                ellipse = np.diag([float(gst.std_dev_major) ** 2, float(gst.std_dev_minor) ** 2])
                horizontal = axes @ ellipse @ axes.T
            covariance = np.zeros((3, 3))
            covariance[:2, :2] = horizontal
            covariance[2, 2] = up**2
            return covariance
        self.sources["hdop"] += 1
        sigma = float(epoch.gga.horizontal_dil or 99.0) * self.uere
        return np.diag([sigma**2, sigma**2, (1.5 * sigma) ** 2])
