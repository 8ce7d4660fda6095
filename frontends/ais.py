"""AIS front-end: NMEA 0183 `!xxVDM` lines from an AIS receiver (a file, UDP, TCP or a serial
port: `frontends.sources`) to `AisReport`s, decoded by pyais.

Multi-part messages (a type 5 spans two sentences) are reassembled by their sequence id,
channel, talker and fragment count, as pyais's own streams do; a fragment without its start or
out of order is counted and dropped, and a message still incomplete when the next one with its
sequence id starts is counted `incomplete`. `!xxVDO` is the receiver's own ship: counted
`own_ship`, never a target. Position reports (1, 2, 3, 18, 19, 27), static data (5, 24) and aids
to navigation (21) come out as reports; every other decoded type is counted by its number only.
Fields the station marks as not available (latitude 91, longitude 181, speed 102.3 kn, course
360, heading 511, second 60-63, dimensions 0) become None.

Stamps: `stamp` is the receive time, from an NMEA 4.10 tag block's `c:` (Unix seconds, or
milliseconds) where the line has one, else the host clock as the line arrives. `fix_stamp`, from
the report's UTC second (position reports and aids carry one), is the latest time with that
second up to the receive time, when that is at most `MAX_REPORT_DELAY` earlier (a report is
heard within seconds of its fix); else None (a file read without its receive times, a receiver
clock that is off, a report without a second).
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from enum import Enum

from pyais.exceptions import AISBaseException
from pyais.messages import AISSentence, NMEAMessage, NMEASentenceFactory

from frontends.nmea import KNOT
from slam.sensors.ais import REPORT_TYPES, AisReport

log = logging.getLogger(__name__)

CLOCK_TOLERANCE = 1.0  # s the receive clock may lag the station's GNSS time
MAX_REPORT_DELAY = 10.0  # s from a report's UTC second to its reception, at most
_NOT_AVAILABLE = {"lat": 91.0, "lon": 181.0, "course": 360.0, "heading": 511}
_SPEED_NOT_AVAILABLE = {27: 63.0}  # kn; other types: 102.3 and above
_DIMENSIONS = ("to_bow", "to_stern", "to_port", "to_starboard")


@dataclass
class AisDecoder:
    """Feed lines in the order they were received; complete reports come out."""

    clock: Callable[[], float] = time.time
    counts: Counter = field(default_factory=Counter)
    _fragments: dict[tuple, list[AISSentence]] = field(default_factory=dict)

    def feed(self, line: str, received: float | None = None) -> list[AisReport]:
        """`received`: when the line arrived (s since epoch); default a tag block's `c:`, else
        the clock now."""
        line = line.strip()
        if not line or line.startswith("#"):
            return []
        sentence = self._sentence(line)
        if sentence is None:
            return []
        received = received if received is not None else _tag_stamp(sentence) or self.clock()
        message = self._assembled(sentence)
        if message is None:
            return []
        return self._report(message, received)

    def flush(self) -> None:
        """The input ended: messages still missing fragments are counted."""
        if self._fragments:
            self.counts["incomplete"] += len(self._fragments)
        self._fragments.clear()

    def _sentence(self, line: str) -> AISSentence | None:
        try:
            sentence = NMEASentenceFactory.produce(line.encode("ascii", errors="replace"))
        except AISBaseException:
            self.counts[_other_sentence(line)] += 1
            return None
        if not isinstance(sentence, AISSentence):  # a Gatehouse wrapper: carries no report
            self.counts["wrapper"] += 1
            return None
        if not sentence.is_valid:
            self.counts["bad_checksum"] += 1
            return None
        return sentence

    def _assembled(self, sentence: AISSentence) -> AISSentence | None:
        if sentence.is_single:
            return sentence
        slot = (sentence.seq_id, sentence.channel, sentence.talker_id, sentence.type,
                sentence.frag_cnt)  # fmt: skip
        if sentence.frag_num == 1:
            if slot in self._fragments:
                self.counts["incomplete"] += 1
            parts = self._fragments[slot] = []
        else:
            parts = self._fragments.get(slot)
        if parts is None:
            self.counts["orphan_fragment"] += 1
            return None
        if sentence.frag_num != len(parts) + 1:
            self.counts["out_of_order_fragment"] += 1
            return None
        parts.append(sentence)
        if len(parts) < sentence.frag_cnt:
            return None
        del self._fragments[slot]
        return NMEAMessage.assemble_from_iterable(parts)

    def _report(self, message: AISSentence, received: float) -> list[AisReport]:
        try:
            decoded = message.decode().asdict()
        except (AISBaseException, ValueError, TypeError, IndexError) as error:
            self.counts["undecodable"] += 1
            log.debug("AIS message not decodable: %s", error)
            return []
        message_type = decoded["msg_type"]
        self.counts[f"type_{message_type}"] += 1
        if message.type == "VDO":
            self.counts["own_ship"] += 1
            return []
        if message_type not in REPORT_TYPES:
            return []
        try:
            report = _to_report(decoded, received)
        except (ValueError, TypeError, KeyError) as error:  # a field that is not what it claims
            self.counts["undecodable"] += 1
            log.debug("AIS type %d not converted: %s", message_type, error)
            return []
        self.counts["reports"] += 1
        return [report]


def run_ais(
    lines: Iterator[str], sink: Callable[[AisReport], None], decoder: AisDecoder | None = None
) -> AisDecoder:
    """Decode `lines` until they end, handing each report to `sink`."""
    decoder = decoder or AisDecoder()
    for line in lines:
        for report in decoder.feed(line):
            sink(report)
    decoder.flush()
    log.info("AIS done: %s", dict(decoder.counts))
    return decoder


def _other_sentence(line: str) -> str:
    """The count a line that is no AIS sentence goes under: its NMEA type, or `unparsable`."""
    head = line.split(",", 1)[0]
    if head[:1] in ("$", "!") and 4 <= len(head) <= 8 and head[1:].isalnum():
        kind = head[3:] if len(head) == 6 else head[1:]
        if kind not in ("VDM", "VDO"):
            return f"other:{head[1:]}"
    return "unparsable"


def _tag_stamp(sentence: AISSentence) -> float | None:
    """A tag block's receive time `c:` (Unix seconds; milliseconds past 1e11), if any."""
    if sentence.tag_block is None:
        return None
    try:
        sentence.tag_block.init()
        value = float(sentence.tag_block.receiver_timestamp)
    except (AISBaseException, TypeError, ValueError):
        return None
    return value / 1000.0 if value > 1e11 else value


def _fix_stamp(received: float, second: int | None) -> float | None:
    """The latest time with the report's UTC second not after the receive time (plus the
    clocks' tolerance); None when that is further back than a report takes to be heard."""
    if second is None:
        return None
    minute = math.floor((received + CLOCK_TOLERANCE) / 60.0) * 60.0
    stamp = minute + second
    if stamp > received + CLOCK_TOLERANCE:
        stamp -= 60.0
    return stamp if received - stamp <= MAX_REPORT_DELAY else None


def _value(decoded: dict, name: str):
    """A field as a plain value (pyais gives enums for codes), None where not available."""
    value = decoded.get(name)
    if isinstance(value, Enum):
        value = value.value
    if value is None or _NOT_AVAILABLE.get(name) == value:
        return None
    return value


def _text(decoded: dict, name: str) -> str | None:
    value = decoded.get(name)
    if not isinstance(value, str):
        return None
    value = value.replace("@", " ").strip()
    return value or None


def _speed(decoded: dict) -> float | None:
    speed = decoded.get("speed")
    if speed is None or speed >= _SPEED_NOT_AVAILABLE.get(decoded["msg_type"], 102.3):
        return None
    return float(speed) * KNOT


def _position(decoded: dict) -> dict:
    latitude, longitude = _value(decoded, "lat"), _value(decoded, "lon")
    if latitude is None or longitude is None or abs(latitude) > 90 or abs(longitude) > 180:
        return {}
    return {"latitude_deg": float(latitude), "longitude_deg": float(longitude)}


def _dimensions(decoded: dict) -> dict:
    values = [decoded.get(name) for name in _DIMENSIONS]
    if any(value is None for value in values) or not any(values):
        return {}  # all zero: "not available"
    return {f"{name}_m": float(value) for name, value in zip(_DIMENSIONS, values, strict=True)}


def _to_report(decoded: dict, received: float) -> AisReport:
    second = decoded.get("second")
    second = second if isinstance(second, int) and 0 <= second <= 59 else None
    course = _value(decoded, "course")
    heading = _value(decoded, "heading")
    ship_type = _value(decoded, "ship_type")
    name = _text(decoded, "full_name") or _text(decoded, "shipname") or _text(decoded, "name")
    return AisReport(
        stamp=received,
        fix_stamp=_fix_stamp(received, second),
        mmsi=int(decoded["mmsi"]),
        message_type=int(decoded["msg_type"]),
        position_accuracy_high=_flag(decoded, "accuracy"),
        speed_mps=_speed(decoded),
        course_deg=None if course is None or course > 360 else float(course),
        heading_deg=None if heading is None or heading > 359 else float(heading),
        navigation_status=_value(decoded, "status"),
        name=name[:40] if name else None,
        callsign=_text(decoded, "callsign"),
        ship_type=ship_type or None,
        aid_type=_value(decoded, "aid_type"),
        virtual_aid=_flag(decoded, "virtual_aid"),
        off_position=_flag(decoded, "off_position"),
        **_position(decoded),
        **_dimensions(decoded),
    )


def _flag(decoded: dict, name: str) -> bool | None:
    value = decoded.get(name)
    return None if value is None else bool(value)
