"""GPS front-end on real receiver output.

Data: ../shared/data/nmea/ublox-zed-f9p-nmea.log - real NMEA 0183 of a u-blox ZED-F9P (HPG 1.11),
static near Dunedin NZ, 29 epochs at 1 Hz; from the GPSD regression logs
(test/daemon/ublox-zed-f9p-nmea.log), BSD terms (../shared/data/nmea/gpsd_COPYING.txt).
"""

import datetime as dt
import socketserver
import subprocess
import sys
import threading
from functools import reduce

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from frontends.gps import run_gps
from frontends.nmea import NmeaAssembler
from frontends.sources import open_source
from slam.measurements import Attitude, GpsFix
from tests.daemon_harness import DaemonProcess, run_cli, wait_until
from tests.shared_data import shared_file

pytestmark = pytest.mark.processes  # processes of its own, or real-time pacing

LOG = "nmea/ublox-zed-f9p-nmea.log"


def _fixes(lines):
    fixes = []
    assembler = run_gps(iter(lines), fixes.append)
    return fixes, assembler


def _checksum(body: str) -> str:
    return f"{reduce(lambda a, c: a ^ ord(c), body, 0):02X}"


@pytest.fixture(scope="module")
def lines():
    return shared_file(LOG).read_text().splitlines()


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
        source = f"file:{shared_file(LOG)}"
        out = run_cli("frontend", "gps", "--source", source, "--connect", daemon.endpoint)
        assert '"fixes": 29' in out
        wait_until(
            lambda: daemon.client.status()["estimator"]["counts"].get("gps_queued") == 29,
            30,
            "29 fixes at the daemon",
        )
        # The receiver alone starts the estimator (its IMU never spoke: level, after gps_wait).
        wait_until(
            lambda: daemon.client.status()["estimator"]["initialized"], 30, "a start on the fixes"
        )
        refused = daemon.client.status()["daemon"]["counts"].get("refused_invalid_message", 0)
    assert refused == 0


def _epoch(lines) -> tuple[str, str, str]:
    rmc, gga, gst = [
        line for line in lines[:60] if line.startswith(("$GNRMC", "$GNGGA", "$GNGST"))
    ][:3]
    return rmc, gga, gst


def _gga_with(gga: str, **fields: str) -> str:
    """The GGA with fields replaced by index name: altitude (9), hdop (8), quality (6)."""
    index = {"quality": 6, "hdop": 8, "altitude": 9}
    parts = gga.split("*")[0][1:].split(",")
    for name, value in fields.items():
        parts[index[name]] = value
    return _sentence(",".join(parts))


def test_proprietary_and_unknown_sentences_are_counted_and_skipped(lines):
    """They used to crash the front-end (`AttributeError: sentence_type`) and leave the recording
    with its header only."""
    noise = [
        _sentence("PFEC,GPatt,123.4,1.2,-0.5"),
        _sentence("PGRME,2.3,M,3.1,M,3.9,M"),
        _sentence("GPGLC,1,2,3"),
        _sentence("PASHR,003956.00,090.00,T,+01.00,-02.00,+00.00,0.100,0.100,0.200,2,1"),
    ]
    mixed = []
    for line in lines:
        mixed.append(line)
        if line.startswith("$GNGGA"):
            mixed.extend(noise[:3])
    clean, _ = _fixes(lines)
    fixes, assembler = _fixes(mixed)
    assert [f.stamp for f in fixes] == [f.stamp for f in clean]
    assert assembler.counts["PFEC"] == 29 and assembler.counts["PGRME"] == 29
    assert assembler.counts["unknown:GPGLC"] == 29
    _, pashr = _fixes([*_epoch(lines)[:2], noise[3], _epoch(lines)[2]])
    assert pashr.counts["PASHR"] == 1


def test_pashr_and_magnetic_heading(lines):
    rmc, gga, gst = _epoch(lines)
    pashr = _sentence("PASHR,003956.00,090.00,T,+01.00,-02.00,+00.00,0.100,0.100,0.200,2,1")
    (fix,), _ = _fixes([rmc, gga, pashr, gst])
    assert fix.heading_deg == pytest.approx(90.0) and fix.heading_sigma_deg == pytest.approx(0.2)
    # A compass: 101.1 deg magnetic, deviation 0, variation 7.1 W -> 94.0 deg true.
    (fix,), _ = _fixes([rmc, gga, _sentence("HCHDG,101.1,,,7.1,W"), gst])
    assert fix.heading_deg == pytest.approx(94.0)
    # No variation: the configured declination, else the World Magnetic Model's at the fix
    # (Dunedin, NZ, April 2019: about 25.5 deg east, NOAA's calculator says 25.6).
    no_variation = _sentence("HCHDG,101.1,,,,")
    assembler = NmeaAssembler(declination_deg=-3.0)
    fixes = [f for line in (rmc, gga, no_variation, gst) for f in assembler.feed(line)]
    assert (fixes + assembler.flush())[0].heading_deg == pytest.approx(98.1)
    (fix,), assembler = _fixes([rmc, gga, no_variation, gst])
    assert fix.heading_deg == pytest.approx(101.1 + 25.5, abs=0.5)
    assert assembler.counts["variation_from_wmm"] == 1


def test_missing_altitude_and_hdop(lines):
    """An empty altitude was 0 m with the horizontal's confidence; an empty HDOP a sigma of
    297 m, refused as absurd by the estimator."""
    rmc, gga, _ = _epoch(lines)
    (fix,), _ = _fixes([rmc, _gga_with(gga, altitude="")])
    assert fix.altitude_m == pytest.approx(1.8)  # mean sea level + the geoid separation
    assert np.sqrt(fix.covariance[2, 2]) == pytest.approx(10.0)
    (fix,), assembler = _fixes([rmc, _gga_with(gga, hdop="", quality="2")])
    assert assembler.sources == {"fix_type": 1}
    assert np.sqrt(fix.covariance[0, 0]) == pytest.approx(1.0)  # DGPS


def test_gga_without_a_date_is_dated_not_dropped(lines):
    """A survey receiver sending GGA and VTG only: every fix was counted `no_date`."""
    undated = [line for line in lines if line.startswith(("$GNGGA", "$GNVTG", "$GNGST"))]
    fixes, assembler = _fixes(undated)
    assert len(fixes) == 29 and assembler.counts["date_from_host"] == 1
    today = dt.datetime.now(dt.UTC).date()
    assert dt.datetime.fromtimestamp(fixes[0].stamp, dt.UTC).date() in (
        today,
        today - dt.timedelta(1),
    )
    assembler = NmeaAssembler(date=dt.date(2019, 4, 12))
    dated = [f for line in undated for f in assembler.feed(line)] + assembler.flush()
    assert [f.stamp for f in dated] == [f.stamp for f in _fixes(lines)[0]]


def test_a_source_without_any_fix_is_an_error(tmp_path):
    path = tmp_path / "empty.nmea"
    path.write_text(
        _sentence("GPGLC,1,2,3") + "\n" + _sentence("GPTXT,01,01,02,ANTSTATUS=OK") + "\n"
    )
    command = ["frontend", "gps", "--source", f"file:{path}", "--record", str(tmp_path / "r")]
    done = subprocess.run(
        [sys.executable, "-m", "transport.cli", *command],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert "gave no GPS fix" in done.stderr and "unknown:GPGLC" in done.stderr
    assert "Traceback" not in done.stderr


def test_pashr_attitude_is_the_ins_orientation(lines):
    """PASHR's roll and pitch were dropped: with an attitude frame they come out as an Attitude
    (heading 90 deg: bow east; roll +1 deg: port up; pitch -2 deg: bow down)."""
    rmc, gga, gst = _epoch(lines)
    pashr = _sentence("PASHR,003956.00,090.00,T,+01.00,-02.00,+00.00,0.100,0.100,0.200,2,1")
    out = []
    run_gps(iter([rmc, gga, pashr, gst]), out.append, NmeaAssembler(attitude_frame_id="imu_link"))
    (attitude,) = [m for m in out if isinstance(m, Attitude)]
    (fix,) = [m for m in out if isinstance(m, GpsFix)]
    assert attitude.stamp == fix.stamp and attitude.frame_id == "imu_link"
    rotation = Rotation.from_quat(attitude.quaternion_xyzw).as_matrix()  # base_link -> ENU
    bow, port = rotation @ [1.0, 0.0, 0.0], rotation @ [0.0, 1.0, 0.0]
    assert bow[0] > 0.99 and bow[2] == pytest.approx(-np.sin(np.radians(2.0)), abs=1e-9)
    assert port[1] > 0.99 and port[2] == pytest.approx(np.sin(np.radians(1.0)), abs=1e-3)
    sigmas = np.degrees(np.sqrt(np.diag(attitude.covariance)))
    np.testing.assert_allclose(sigmas, [0.1, 0.1, 0.2])
    # Without an attitude frame PASHR gives the heading only, as before.
    assert all(isinstance(m, GpsFix) for m in _fixes([rmc, gga, pashr, gst])[0])
