"""The example mTLS + ACL config: an autopilot cannot inject a GPS fix; a sensor can."""

import signal
import subprocess

import pytest

from slam.measurements import GpsFix
from tests.daemon_harness import PREFIX, DaemonProcess, wait_until
from tests.factories import scenario, simulate
from transport.service.client import SlamClient
from transport.service.configfile import CONFIG_DIR
from transport.service.daemon import segment_paths
from transport.wire.recording import read_messages
from transport.wire.schema import encode, from_measurement

pytestmark = [pytest.mark.slow, pytest.mark.processes]  # real daemon processes

EXAMPLE = CONFIG_DIR / "examples" / "secure-nautilus.toml"
CERTS = "/etc/asv-slam/certs"


def _certificates(folder):
    def openssl(*args):
        subprocess.run(["openssl", *args], check=True, capture_output=True)

    openssl(
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        f"{folder}/ca.key",
        "-out",
        f"{folder}/ca.pem",
        "-days",
        "2",
        "-subj",
        "/CN=asv-ca",
    )
    for name in ("slamd", "sensor", "autopilot"):
        (folder / f"{name}.ext").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
        openssl(
            "req",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-keyout",
            f"{folder}/{name}.key",
            "-out",
            f"{folder}/{name}.csr",
            "-subj",
            f"/CN={name}",
        )
        openssl(
            "x509",
            "-req",
            "-in",
            f"{folder}/{name}.csr",
            "-CA",
            f"{folder}/ca.pem",
            "-CAkey",
            f"{folder}/ca.key",
            "-CAcreateserial",
            "-out",
            f"{folder}/{name}.pem",
            "-days",
            "2",
            "-extfile",
            f"{folder}/{name}.ext",
        )


def _tls(folder, name):
    return {
        "transport/link/tls": {
            "root_ca_certificate": f"{folder}/ca.pem",
            "enable_mtls": True,
            "connect_certificate": f"{folder}/{name}.pem",
            "connect_private_key": f"{folder}/{name}.key",
        }
    }


def test_autopilot_cannot_inject_gps(tmp_path):
    certs = tmp_path / "certs"
    certs.mkdir()
    _certificates(certs)
    config = tmp_path / "secure.toml"
    config.write_text(EXAMPLE.read_text().replace(CERTS, str(certs)))
    fixes = [
        m
        for m in simulate(scenario(legs=scenario().legs[:1])).measurements
        if isinstance(m, GpsFix)
    ]
    daemon = DaemonProcess(
        tmp_path / "data", config=str(config), client_settings=_tls(certs, "autopilot")
    )
    daemon.start(endpoint=f"tls/127.0.0.1:{daemon.port}")
    endpoint = [f"tls/localhost:{daemon.port}"]
    try:
        with (
            SlamClient(endpoint, PREFIX, _tls(certs, "autopilot")) as autopilot,
            SlamClient(endpoint, PREFIX, _tls(certs, "sensor")) as sensor,
        ):
            autopilot.wait_alive()
            sensor.wait_alive()
            autopilot.session.put(f"{PREFIX}/sensors/gps", encode(from_measurement(fixes[0])))
            sensor.session.put(f"{PREFIX}/sensors/gps", encode(from_measurement(fixes[1])))
            wait_until(lambda: daemon.received() >= 1, 20, "the sensor's fix")
            # The autopilot may query.
            wait_until(lambda: autopilot.status()["estimator"]["caught_up"], 20, "the estimator")
            status = autopilot.status()
            with pytest.raises(Exception, match="no reply"):
                sensor.status()  # a sensor may not
    finally:
        # SIGTERM drains the queue: whatever reached the daemon is now in its recording. The
        # autopilot's put travelled its link before its answered query, so it had arrived.
        daemon.kill(signal.SIGTERM)
    assert status["estimator"]["counts"]["gps_queued"] == 1
    recorded = [m for f in segment_paths(tmp_path / "data") for _, m in read_messages(f)]
    assert [m.stamp for m in recorded] == [fixes[1].stamp]
