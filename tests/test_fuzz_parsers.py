"""Fuzz of the front-end parsers (NMEA 0183, IMU CSV, raw clouds and images): mutated and
garbage input never raises out of them, and what they emit the wire schema accepts or the
front-end job counts and skips (seeded)."""

import json
from functools import reduce

import numpy as np

from frontends.imu import ImuCsvParser
from frontends.nmea import NmeaAssembler
from transport.service.configfile import load_vessel
from transport.tools.frontend_jobs import LineInput, Output, gps_frontend, imu_frontend
from transport.wire.raw import RawDataError, decode, encode_cloud, encode_image
from transport.wire.recording import read_messages

CASES = 5_000


def _sentence(body: str) -> str:
    return f"${body}*{reduce(lambda a, c: a ^ ord(c), body, 0):02X}"


NMEA = [
    _sentence("GNRMC,003956.00,A,4552.65403,S,17030.00668,E,0.025,,120419,,,A,V"),
    _sentence("GNGGA,003956.00,4552.65403,S,17030.00668,E,1,12,0.64,14.2,M,1.8,M,,"),
    _sentence("GNGST,003956.00,16,2.3,1.5,87.8,2.3,3.5,4.0"),
    _sentence("GNVTG,,T,,M,0.025,N,0.046,K,A"),
    _sentence("GPHDT,88.42,T"),
    _sentence("HCHDG,101.1,,,7.1,W"),
    _sentence("PASHR,003956.00,090.00,T,+01.00,-02.00,+00.00,0.100,0.100,0.200,2,1"),
]
IMU = ["1760000000.000,0.1,0.2,9.81,0.01,0.02,0.03,0,0,0,1"]


def _mutate(rng: np.random.Generator, line: str, checksum: bool) -> str:
    choice = rng.integers(7)
    if choice == 0:  # a character flipped
        i = int(rng.integers(len(line)))
        line = line[:i] + chr(int(rng.integers(32, 0x2FF))) + line[i + 1 :]
    elif choice == 1:
        line = line[: int(rng.integers(len(line)))]
    elif choice == 2:  # a field replaced by an extreme, a word or nothing
        fields = line.split(",")
        i = int(rng.integers(len(fields)))
        fields[i] = str(rng.choice(["9999999", "-1e308", "nan", "inf", "", "x", "1e30", "-0"]))
        line = ",".join(fields)
    elif choice == 3:
        line = line.replace(",", ",,", 1)
    elif choice == 4:
        line = "".join(chr(int(c)) for c in rng.integers(0, 0x7F, int(rng.integers(1, 120))))
    elif choice == 5:
        line = line * int(rng.integers(2, 50))
    else:
        line = line.replace("A", "V")
    if checksum and line.startswith("$") and "*" in line:  # a well-formed lie, at times
        body = line[1:].split("*")[0]
        line = _sentence(body) if rng.random() < 0.5 else line
    return line


def test_nmea_assembler_survives_mutated_sentences():
    rng = np.random.default_rng(1)
    assembler = NmeaAssembler()
    fixes = []
    for _ in range(CASES):
        line = str(rng.choice(NMEA))
        fixes += assembler.feed(_mutate(rng, line, checksum=True) if rng.random() < 0.7 else line)
    fixes += assembler.flush()
    assert fixes and sum(assembler.counts.values()) >= CASES * 0.5
    for fix in fixes:
        assert np.isfinite(fix.covariance).all() and np.isfinite(fix.stamp)


def test_imu_parser_survives_mutated_lines_even_before_any_header():
    rng = np.random.default_rng(2)
    parser = ImuCsvParser()
    for _ in range(CASES):
        parser.feed(_mutate(rng, IMU[0], checksum=False))
    assert parser.counts["bad_line"] > 0 and parser.counts["samples"] > 0


def test_gps_and_imu_jobs_skip_what_the_schema_refuses(tmp_path):
    """A parsed value out of the wire's range (a stamp in 2200, a latitude past the pole) used to
    stop the front-end with a validation traceback."""
    config = load_vessel("nautilus")
    nmea = tmp_path / "bad.nmea"
    lines = [
        *NMEA[:3],
        _sentence("GNGGA,003957.00,9552.65403,S,17030.00668,E,1,12,0.64,14.2,M,1.8,M,,"),
    ]
    lines += [_sentence("GNRMC,003958.00,A,4552.65403,S,17030.00668,E,0.025,,120419,,,A,V")]
    lines += [_sentence("GNGGA,003958.00,4552.65403,S,17030.00668,E,1,12,0.64,14.2,M,1.8,M,,")]
    nmea.write_text("\n".join(lines) + "\n")
    record = tmp_path / "gps.jsonl"
    counts = gps_frontend(config, LineInput(f"file:{nmea}"), Output(record), 3.0)
    assert counts["counts"]["refused_by_schema"] == 1
    assert sum(1 for _ in read_messages(record)) == 2
    imu = tmp_path / "bad.csv"
    good = [f"{1760000000 + 0.01 * i:.2f},0.1,0.2,9.81,0.01,0.02,0.03" for i in range(25)]
    good[12] = "7258118400.0,0.1,0.2,9.81,0.01,0.02,0.03"  # 2200-01-01
    imu.write_text("\n".join(good) + "\n")
    record = tmp_path / "imu.jsonl"
    counts = imu_frontend(config, LineInput(f"file:{imu}"), Output(record), 10, 50.0)
    assert counts["counts"]["refused_by_schema"] == 1
    samples = sum(len(m.samples) for _, m in read_messages(record))
    assert samples == 24


def test_raw_decode_refuses_garbage_with_its_reason():
    rng = np.random.default_rng(3)
    cloud, cloud_header = encode_cloud(1760000000.0, "lidar", rng.normal(size=(50, 3)))
    image, image_header = encode_image(
        1760000000.0, "camera", rng.integers(0, 255, (8, 8, 3), dtype=np.uint8)
    )
    headers = [cloud_header, image_header, b"", b"[]", b'{"schema": 1}', b"\xff\xfe", b"{" * 500]
    headers.append(json.dumps({**json.loads(cloud_header), "stamp": "nan"}).encode())
    headers.append(json.dumps({**json.loads(cloud_header), "points": "many"}).encode())
    refused = 0
    for _ in range(CASES // 5):
        payload = bytearray(cloud if rng.random() < 0.5 else image)
        for _ in range(int(rng.integers(0, 5))):
            payload[int(rng.integers(len(payload)))] = int(rng.integers(256))
        payload = bytes(payload[: int(rng.integers(len(payload) + 1))])
        header = headers[int(rng.integers(len(headers)))]
        try:
            decode(payload, header if rng.random() < 0.95 else None)
        except RawDataError:
            refused += 1
    assert refused > 0
