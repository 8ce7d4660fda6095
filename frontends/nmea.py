"""NMEA 0183 -> GPS fixes: sentences grouped into epochs by their UTC time tag.

Per epoch: GGA gives position, fix quality, satellites, HDOP and the geoid separation (GGA's
altitude is above mean sea level; WGS84 ellipsoidal height = altitude + separation); GST gives the
position error's standard deviations (and its ellipse, when the receiver reports it); RMC or ZDA
give the date; VTG (else RMC) the speed and course over ground; HDT or THS the true heading of a
dual-antenna receiver or gyrocompass, PASHR that of an INS (with its accuracy), HDG a magnetic
compass's (made true with the sentence's variation, else a configured declination, else the
World Magnetic Model's at the fix). Without GST the covariance falls back to HDOP x a configured
UERE, and without HDOP to the typical accuracy of the fix type (`FIX_TYPE_SIGMA`).

As receivers speak it: a GGA without altitude is at mean sea level with a vertical sigma of
`UNKNOWN_ALTITUDE_SIGMA` (a boat floats there to within a few metres), not at 0 with the
horizontal's confidence. Without RMC or ZDA the date is `date` if given, else the host clock's
UTC date at the first fix (rolling over when the time of day does). Sentences with a bad
checksum, that do not parse, of an unknown or proprietary type are counted by kind and type
(`counts`) and skipped (pynmea2 verifies the checksums).

VTG, HDT, THS, HDG and PASHR join the epoch of the last time-tagged sentence (RMC, GGA or GST),
which is the order receivers send them in.
"""

from __future__ import annotations

import datetime as dt
import logging
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
import pynmea2
from pynmea2.types.proprietary.ash import ASHRATT
from scipy.spatial.transform import Rotation

from slam.measurements import Attitude, GpsFix

log = logging.getLogger(__name__)

KNOT = 1852.0 / 3600.0  # m/s


# 1-sigma horizontal accuracy by GGA fix quality when HDOP is missing (m): single point, DGPS or
# SBAS, PPS, RTK fixed, RTK float, dead reckoning, manual, simulator.
FIX_TYPE_SIGMA = {1: 3.0, 2: 1.0, 3: 3.0, 4: 0.02, 5: 0.3, 6: 10.0, 7: 10.0, 8: 10.0}
UNKNOWN_ALTITUDE_SIGMA = 10.0  # m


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
    heading_sigma_deg: float | None = None
    magnetic: tuple[float, float | None] | None = None  # HDG: heading + deviation, variation
    speed_mps: float | None = None
    course_deg: float | None = None
    ground_from_vtg: bool = False
    attitude: pynmea2.ProprietarySentence | None = None  # PASHR: an INS's roll and pitch too


@dataclass
class NmeaAssembler:
    """Feed lines in the order the receiver sent them; complete epochs come out as GpsFix."""

    frame_id: str = "gps_antenna"
    uere: float = 3.0  # m, user equivalent range error for the HDOP fallback
    date: dt.date | None = None  # for receivers that send no RMC or ZDA
    declination_deg: float | None = None  # magnetic variation, east positive, for HDG
    # The frame PASHR's roll, pitch and heading describe (an INS's): with one, each epoch's
    # PASHR also comes out as an Attitude of it; None: PASHR gives the heading only.
    attitude_frame_id: str | None = None
    counts: Counter = field(default_factory=Counter)
    sources: Counter = field(default_factory=Counter)  # covariance from "gst", "hdop", "fix_type"
    _date: dt.date | None = None
    _receiver_date: bool = False
    _last_time: dt.time | None = None
    _epoch: _Epoch | None = None

    def feed(self, line: str) -> list[GpsFix | Attitude]:
        line = line.strip()
        if not line or line.startswith("#"):
            return []
        try:
            sentence = pynmea2.parse(line, check=True)
        except pynmea2.ChecksumError:
            self.counts["bad_checksum"] += 1
            return []
        except pynmea2.SentenceTypeError:
            self.counts[f"unknown:{line[1:6]}"] += 1
            return []
        except (pynmea2.ParseError, ValueError, TypeError):
            self.counts["unparsable"] += 1
            return []
        self.counts[_type_of(sentence)] += 1
        try:
            return self._take(sentence)
        except (ValueError, TypeError, AttributeError):  # a field that is not what it claims
            self.counts["unparsable"] += 1
            return []

    def flush(self) -> list[GpsFix | Attitude]:
        epoch, self._epoch = self._epoch, None
        try:
            return self._emit(epoch)
        except (ValueError, TypeError, AttributeError):  # a field that is not what it claims
            self.counts["unparsable"] += 1
            return []

    def _take(self, sentence) -> list[GpsFix | Attitude]:
        if isinstance(sentence, pynmea2.ZDA) and sentence.year:
            self._dated(dt.date(int(sentence.year), int(sentence.month), int(sentence.day)))
        if isinstance(sentence, (pynmea2.VTG, pynmea2.HDT, THS, pynmea2.HDG, ASHRATT)):
            if self._epoch is not None:
                self._take_untimed(sentence, self._epoch)
            return []
        stamp = getattr(sentence, "timestamp", None)
        if not isinstance(sentence, (pynmea2.GGA, pynmea2.GST, pynmea2.RMC)) or stamp is None:
            return []
        if not isinstance(stamp, dt.time):  # pynmea2 hands back a time it cannot read as text
            self.counts["bad_time"] += 1
            return []
        fixes = []
        if self._epoch is not None and self._epoch.time != stamp:
            fixes = self.flush()
        if isinstance(sentence, pynmea2.RMC) and sentence.datestamp:
            self._dated(sentence.datestamp)  # this epoch's date: the last one is out already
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
        elif isinstance(sentence, ASHRATT):
            if sentence.true_heading is not None and sentence.is_true_heading == "T":
                epoch.heading_deg = float(sentence.true_heading) % 360.0
                accuracy = sentence.heading_accuracy
                epoch.heading_sigma_deg = float(accuracy) if accuracy else None
                epoch.attitude = sentence
        elif isinstance(sentence, pynmea2.HDG):
            self._take_magnetic(sentence, epoch)
        elif sentence.heading not in (None, ""):
            epoch.heading_deg = float(sentence.heading) % 360.0

    def _take_magnetic(self, sentence: pynmea2.HDG, epoch: _Epoch) -> None:
        if sentence.heading in (None, ""):
            return
        heading = float(sentence.heading) + _signed(sentence.deviation, sentence.dev_dir)
        variation = None
        if sentence.variation not in (None, ""):
            variation = _signed(sentence.variation, sentence.var_dir)
        epoch.magnetic = (heading, variation)

    def _set_ground(self, epoch: _Epoch, knots, course) -> None:
        if knots in (None, ""):
            return
        epoch.speed_mps = float(knots) * KNOT
        epoch.course_deg = None if course in (None, "") else float(course) % 360.0

    def _emit(self, epoch: _Epoch | None) -> list[GpsFix | Attitude]:
        if epoch is None or epoch.gga is None:
            return []
        gga = epoch.gga
        quality = int(gga.gps_qual or 0)
        if quality == 0 or gga.latitude is None or not gga.lat:
            self.counts["no_fix"] += 1
            return []
        when = dt.datetime.combine(self._day(epoch.time), epoch.time)
        if when.tzinfo is None:
            when = when.replace(tzinfo=dt.UTC)
        covariance = self._covariance(epoch)
        if gga.altitude in (None, ""):
            self.counts["altitude_missing"] += 1
            covariance[2, 2] = UNKNOWN_ALTITUDE_SIGMA**2
        height = float(gga.altitude or 0.0) + float(gga.geo_sep or 0.0)
        if epoch.magnetic is not None and epoch.heading_deg is None:
            epoch.heading_deg = self._true_heading(epoch.magnetic, gga, when)
        self.counts["fixes"] += 1
        attitude = self._attitude(epoch.attitude, when.timestamp())
        return [
            *attitude,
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
                heading_sigma_deg=epoch.heading_sigma_deg,
                speed_mps=epoch.speed_mps,
                course_deg=epoch.course_deg,
            ),
        ]

    def _attitude(self, sentence, stamp: float) -> list[Attitude]:
        """PASHR's attitude as an Attitude of `attitude_frame_id` (ENU, x forward, y left):
        heading clockwise from true north, roll positive with port up, pitch with bow up (an
        INS's forward-right-down axes), each with its accuracy (deg, 1 sigma)."""
        if self.attitude_frame_id is None or sentence is None:
            return []
        if sentence.roll is None or sentence.pitch is None:
            return []
        rotation = Rotation.from_euler(
            "ZYX",
            [90.0 - float(sentence.true_heading), -float(sentence.pitch), float(sentence.roll)],
            degrees=True,
        )
        sigmas = [sentence.roll_accuracy, sentence.pitch_accuracy, sentence.heading_accuracy]
        covariance = None
        if all(sigma for sigma in sigmas):
            covariance = np.diag(np.radians([float(sigma) for sigma in sigmas]) ** 2)
        self.counts["attitudes"] += 1
        return [Attitude(stamp, self.attitude_frame_id, rotation.as_quat(), covariance)]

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
        if epoch.gga.horizontal_dil in (None, ""):
            self.sources["fix_type"] += 1
            sigma = FIX_TYPE_SIGMA.get(int(epoch.gga.gps_qual), FIX_TYPE_SIGMA[1])
        else:
            self.sources["hdop"] += 1
            sigma = float(epoch.gga.horizontal_dil) * self.uere
        return np.diag([sigma**2, sigma**2, (1.5 * sigma) ** 2])

    def _dated(self, date: dt.date) -> None:
        self._date, self._receiver_date = date, True

    def _day(self, time: dt.time) -> dt.date:
        """The date of an epoch: from RMC/ZDA, else `date`, else the host's UTC date; without
        the receiver's, a time of day that goes back by more than 12 h is the next day."""
        if self._date is None:
            source = "date_given" if self.date is not None else "date_from_host"
            self._date = self.date or dt.datetime.now(dt.UTC).date()
            self.counts[source] += 1
            log.warning("no RMC or ZDA: fixes dated %s (%s)", self._date, source)
        elif (
            not self._receiver_date
            and self._last_time is not None
            and _seconds(time) < _seconds(self._last_time) - 43200
        ):
            self._date += dt.timedelta(days=1)
        self._last_time = time
        return self._date

    def _true_heading(self, magnetic, gga, when: dt.datetime) -> float:
        heading, variation = magnetic
        if variation is None:
            variation = self.declination_deg
        if variation is None:
            variation = _declination(float(gga.latitude), float(gga.longitude), when)
            self.counts["variation_from_wmm"] += 1
        return (heading + variation) % 360.0


def _type_of(sentence) -> str:
    """A talker sentence's type (GGA); a proprietary one's with its P and maker (PGRME, PASHR,
    PFEC when pynmea2 knows no more of it)."""
    if not isinstance(sentence, pynmea2.ProprietarySentence):
        return sentence.sentence_type
    if isinstance(sentence, ASHRATT):
        return "PASHR"
    return f"P{getattr(sentence, 'sentence_type', None) or sentence.manufacturer}"


def _signed(value, direction) -> float:
    if value in (None, ""):
        return 0.0
    return float(value) * (-1.0 if direction == "W" else 1.0)


def _seconds(time: dt.time) -> float:
    return time.hour * 3600 + time.minute * 60 + time.second + time.microsecond * 1e-6


def _declination(latitude: float, longitude: float, when: dt.datetime) -> float:
    """Magnetic declination (deg, east positive) from the World Magnetic Model."""
    from pygeomag import GeoMag  # loads the model's coefficients: only for a compass

    start = dt.datetime(when.year, 1, 1, tzinfo=dt.UTC)
    year = when.year + (when - start).total_seconds() / (365.25 * 86400)
    return float(
        GeoMag().calculate(latitude, longitude, 0.0, year, allow_date_outside_lifespan=True).d
    )
