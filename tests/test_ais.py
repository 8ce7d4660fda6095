"""The AIS front-end (frontends.ais): a real receiver's capture decoded as pyais decodes it,
multi-part messages reassembled, own-ship and bad sentences counted, never a crash; and the
reports' stamps, units and "not available" values."""

from collections import Counter

import pytest
from pyais.encode import encode_dict
from pyais.stream import IterMessages

from frontends.ais import KNOT, AisDecoder, run_ais
from frontends.sources import open_source
from slam.errors import SlamError
from tests.factories import vessel
from tests.shared_data import shared_file
from transport.tools.frontend_jobs import LineInput, Output, ais_frontend
from transport.wire.recording import read_messages
from transport.wire.schema import decode_input, encode, from_measurement, to_measurements

CAPTURE = "nmea/ais-nmea-type6-fid55.log"


def _sentences(fields: dict, sentence_type: str = "VDM", **options) -> list[str]:
    return encode_dict(fields, talker_id="AI", sentence_type=sentence_type, **options)


def _position(mmsi: int = 211000001, **fields) -> dict:
    report = {"type": 1, "mmsi": mmsi, "lat": 54.5, "lon": 10.1, "speed": 5.0, "course": 90.0}
    return report | {"heading": 88, "second": 30, "accuracy": 1} | fields


STATIC = {
    "type": 5,
    "mmsi": 211000001,
    "shipname": "TEST VESSEL",
    "callsign": "DA1234",
    "ship_type": 70,
    "to_bow": 20,
    "to_stern": 5,
    "to_port": 3,
    "to_starboard": 4,
}


def _decode_all(lines: list[str], received: float = 1.8e9) -> tuple[list, Counter]:
    decoder = AisDecoder(clock=lambda: received)
    reports = [report for line in lines for report in decoder.feed(line)]
    decoder.flush()
    return reports, decoder.counts


def test_the_real_capture_decodes_as_pyais_decodes_it():
    path = shared_file(CAPTURE)
    lines = path.read_text(encoding="ascii").splitlines()
    expected = Counter(f"type_{m.decode().msg_type}" for m in IterMessages.from_strings(lines))
    reports = []
    counts = run_ais(open_source(f"file:{path}"), reports.append).counts
    assert {name: n for name, n in counts.items() if name.startswith("type_")} == expected
    # Every multi-part start line of a type 5 became one report: none left incomplete.
    starts = [line for line in lines if line.split(",")[1:3] == ["2", "1"]]
    assert expected["type_5"] == 130 and len(starts) >= 130
    assert not counts["incomplete"] and not counts["orphan_fragment"]
    assert sum(r.message_type == 5 for r in reports) == 130
    assert all(r.name for r in reports if r.message_type == 5)
    # Own ship (VDO): counted, never a target.
    own = [line for line in lines if line[3:6] == "VDO"]
    own_reports, own_counts = _decode_all(own)
    assert own and not own_reports and own_counts["own_ship"] == counts["own_ship"] == 4
    # Every report travels the wire schema unchanged.
    for report in reports:
        assert to_measurements(decode_input(encode(from_measurement(report)))) == [report]


def test_a_type_5_split_around_other_traffic_is_reassembled():
    first, second = _sentences(STATIC, radio_channel="A", seq_id=3)
    between = _sentences(_position(mmsi=211000009), radio_channel="B")[0]
    reports, counts = _decode_all([first, between, second])
    assert [r.message_type for r in reports] == [1, 5]
    static = reports[1]
    assert (static.name, static.callsign, static.ship_type) == ("TEST VESSEL", "DA1234", 70)
    assert (static.to_bow_m, static.to_stern_m, static.to_port_m, static.to_starboard_m) == (
        20.0,
        5.0,
        3.0,
        4.0,
    )
    assert counts["reports"] == 2 and counts["type_5"] == 1


def test_bad_sentences_are_counted_by_reason_and_skipped():
    first, second = _sentences(STATIC, seq_id=4)
    good = _sentences(_position())[0]
    corrupt = good[:-2] + ("00" if good[-2:] != "00" else "11")
    lines = [
        second,  # a second fragment whose first was never heard
        corrupt,
        "$PGRMZ,246,f,3*1B",
        "$GPGGA,,,,,,0,,,,,,,,*66",
        "garbage \x00\xff",
        "!AIVDM,1,1,,A,,0*26",  # no payload
        "",
        first,  # and the input ends before its second part
        good,
    ]
    reports, counts = _decode_all(lines)
    assert [r.mmsi for r in reports] == [211000001]
    assert counts["orphan_fragment"] == 1
    assert counts["bad_checksum"] == 1
    assert counts["other:PGRMZ"] == 1 and counts["other:GPGGA"] == 1
    assert counts["unparsable"] + counts["undecodable"] == 2
    assert counts["incomplete"] == 1


def test_units_and_not_available_values():
    reports, _ = _decode_all(_sentences(_position()))
    report = reports[0]
    assert report.speed_mps == pytest.approx(5.0 * KNOT)
    assert (report.course_deg, report.heading_deg) == (90.0, 88.0)
    assert report.position_accuracy_high is True
    blank = _position(lat=91, lon=181, speed=102.3, course=360, heading=511, second=60)
    reports, _ = _decode_all(_sentences(blank))
    report = reports[0]
    assert report.latitude_deg is None and report.longitude_deg is None
    missing = (report.speed_mps, report.course_deg, report.heading_deg, report.fix_stamp)
    assert missing == (None, None, None, None)
    aid = {"type": 21, "mmsi": 992110001, "lat": 54.51, "lon": 10.12, "aid_type": 22}
    aid |= {"name": "HARBOUR ENTRANCE 1", "second": 5, "accuracy": 1}
    reports, _ = _decode_all(_sentences(aid))
    assert (reports[0].name, reports[0].aid_type, reports[0].to_bow_m) == (
        "HARBOUR ENTRANCE 1",  # up to 20 characters in type 21 itself
        22,
        None,  # all dimensions 0: not available
    )


def test_stamps_from_the_tag_block_and_the_reports_utc_second():
    received = 1_800_000_017.25  # hh:mm:17.25 UTC
    line = _sentences(_position(second=16))[0]
    tagged = f"\\s:rx1,c:{received:.0f}*00\\{line}"
    (report,), _ = _decode_all([tagged], received=0.0)
    assert report.stamp == 1_800_000_017.0  # heard: the tag block's time
    assert report.fix_stamp == 1_800_000_016.0  # fixed: its minute, the report's second
    (report,), _ = _decode_all([line], received=received)
    assert (report.stamp, report.fix_stamp) == (received, 1_800_000_016.0)
    # A second that cannot be this report's (heard 40 s after it): no fix time.
    (report,), _ = _decode_all(_sentences(_position(second=37)), received=received)
    assert (report.stamp, report.fix_stamp, report.fixed_at) == (received, None, received)
    # A report without a UTC second (static data) has none either.
    reports, _ = _decode_all(_sentences(STATIC), received=received)
    assert reports[0].fix_stamp is None


def test_the_front_end_records_its_reports_and_refuses_a_source_without_any(tmp_path):
    source = tmp_path / "ais.nmea"
    source.write_text("\n".join([*_sentences(STATIC), *_sentences(_position())]) + "\n")
    recording = tmp_path / "ais.jsonl"
    config = vessel()
    counts = ais_frontend(config, LineInput(f"file:{source}"), Output(record=recording))
    assert counts["counts"]["reports"] == 2
    measurements = [m for _, message in read_messages(recording) for m in to_measurements(message)]
    assert [m.message_type for m in measurements] == [5, 1]
    empty = tmp_path / "gps.nmea"
    empty.write_text("$GPGGA,,,,,,0,,,,,,,,*66\n")
    with pytest.raises(SlamError, match="gave no AIS report"):
        ais_frontend(config, LineInput(f"file:{empty}"), Output(record=tmp_path / "x.jsonl"))
