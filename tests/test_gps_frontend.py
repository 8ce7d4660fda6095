"""GPS front-end on real receiver output.

Data: ../shared/data/nmea/ublox-zed-f9p-nmea.log - real NMEA 0183 of a u-blox ZED-F9P (HPG 1.11),
static near Dunedin NZ, 29 epochs at 1 Hz; from the GPSD regression logs
(test/daemon/ublox-zed-f9p-nmea.log), BSD terms (../shared/data/nmea/gpsd_COPYING.txt).
"""

import datetime as dt
import socketserver
import threading
from functools import reduce
from pathlib import Path

import numpy as np
import pytest

from frontends.gps import run_gps
from frontends.nmea import NmeaAssembler
from frontends.sources import open_source
from tests.daemon_harness import DaemonProcess, run_cli, wait_until

LOG = Path(__file__).resolve().parents[2] / "shared" / "data" / "nmea" / "ublox-zed-f9p-nmea.log"


def _fixes(lines):
    fixes = []
    assembler = run_gps(iter(lines), fixes.append)
    return fixes, assembler


def _checksum(body: str) -> str:
    return f"{reduce(lambda a, c: a ^ ord(c), body, 0):02X}"


@pytest.fixture(scope="module")
def lines():
    if not LOG.exists():
        pytest.fail(f"test data missing: {LOG}")
    return LOG.read_text().splitlines()


def test_real_receiver_log(lines):
    fixes, assembler = _fixes(lines)
    assert len(fixes) == 29 and assembler.counts["GGA"] == 29
    assert assembler.sources == {"gst": 29}
    first = fixes[0]
    assert first.stamp == dt.datetime(2019, 4, 12, 0, 39, 56, tzinfo=dt.UTC).timestamp()
    assert np.allclose(np.diff([f.stamp for f in fixes]), 1.0)
    assert abs(first.latitude_deg - (-45 - 52.65403 / 60)) < 1e-9
    assert abs(first.longitude_deg - (170 + 30.00668 / 60)) < 1e-9
    assert first.altitude_m == pytest.approx(14.2 + 1.8)  # MSL + geoid separation
    # GST: sigma latitude 2.3 m (north), longitude 3.5 m (east), altitude 4.0 m.
    assert np.allclose(np.sqrt(np.diag(first.covariance)), [3.5, 2.3, 4.0])
    assert first.fix_type == 1 and first.satellites == 12
    # VTG: 0.025 kn and no course at rest; no heading sentence in this log.
    assert first.speed_mps == pytest.approx(0.025 * 1852 / 3600)
    assert first.course_deg is None and first.heading_deg is None


def _sentence(body: str) -> str:
    return f"${body}*{_checksum(body)}"


def test_heading_and_course_sentences(lines):
    """A dual-antenna receiver's epoch: HDT or THS heading, VTG course; THS flagged invalid and a
    VTG marked not valid are dropped; RMC gives speed and course when VTG is missing."""
    epoch = [line for line in lines[:60] if line.startswith(("$GNRMC", "$GNGGA", "$GNGST"))]
    rmc, gga, gst = epoch[:3]
    moving_rmc = rmc.split("*")[0][1:].replace(",0.025,,", ",4.10,93.5,")
    cases = {
        "hdt+vtg": (
            [_sentence("GNVTG,92.1,T,,M,3.90,N,7.22,K,A"), _sentence("GPHDT,88.42,T")],
            (88.42, 3.90, 92.1),
        ),
        "ths": ([_sentence("GNTHS,271.5,A")], (271.5, 4.10, 93.5)),
        "invalid": (
            [_sentence("GNTHS,271.5,V"), _sentence("GNVTG,92.1,T,,M,3.9,N,7.2,K,N")],
            (None, 4.10, 93.5),
        ),
    }
    for name, (extra, (heading, knots, course)) in cases.items():
        fixes, assembler = _fixes([_sentence(moving_rmc), *extra, gga, gst])
        assert len(fixes) == 1, name
        fix = fixes[0]
        assert fix.heading_deg == (None if heading is None else pytest.approx(heading)), name
        assert fix.speed_mps == pytest.approx(knots * 1852 / 3600), name
        assert fix.course_deg == pytest.approx(course), name
    assert assembler.counts["heading_invalid"] == 1 and assembler.counts["ground_invalid"] == 1


def test_corrupted_copy_counts_errors(lines):
    corrupted, gga_seen = [], 0
    for line in lines:
        if line.startswith("$GNGGA"):
            gga_seen += 1
            if gga_seen == 5:  # a flipped checksum
                line = line[:-2] + ("00" if line[-2:] != "00" else "01")
            elif gga_seen == 10:  # the fix drops to quality 0
                fields = line[1:].split("*")[0].split(",")
                fields[6] = "0"
                body = ",".join(fields)
                line = f"${body}*{_checksum(body)}"
        corrupted.append(line)
    corrupted.insert(40, "$GNGGA,garbage")
    fixes, assembler = _fixes(corrupted)
    # The flipped checksum and the garbage line (it has none) are both refused and counted.
    assert assembler.counts["bad_checksum"] + assembler.counts["unparsable"] == 2
    assert assembler.counts["bad_checksum"] >= 1
    assert assembler.counts["no_fix"] == 1
    assert len(fixes) == 27
    assert all(f.fix_type == 1 for f in fixes)


def test_hdop_fallback_without_gst(lines):
    fixes, assembler = _fixes([line for line in lines if "GST" not in line])
    assert assembler.sources == {"hdop": 29}
    assert np.allclose(np.sqrt(fixes[0].covariance[0, 0]), 0.64 * NmeaAssembler().uere)


def test_tcp_source(lines):
    payload = ("\r\n".join(lines) + "\r\n").encode()

    class Handler(socketserver.BaseRequestHandler):
        def handle(self):
            self.request.sendall(payload)

    with socketserver.TCPServer(("127.0.0.1", 0), Handler) as server:
        threading.Thread(target=server.handle_request, daemon=True).start()
        port = server.server_address[1]
        fixes, _ = _fixes(open_source(f"tcp:127.0.0.1:{port}", timeout=10))
    assert len(fixes) == 29


@pytest.mark.slow
def test_frontend_process_feeds_a_live_daemon(tmp_path, lines):
    with DaemonProcess(tmp_path / "data") as daemon:
        out = run_cli("frontend", "gps", "--source", f"file:{LOG}", "--connect", daemon.endpoint)
        assert '"fixes": 29' in out
        wait_until(
            lambda: daemon.client.status()["estimator"]["counts"].get("gps_queued") == 29,
            30,
            "29 fixes at the daemon",
        )
        refused = daemon.client.status()["daemon"]["counts"].get("refused_invalid_message", 0)
    assert refused == 0
