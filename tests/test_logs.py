"""With --log-format json every line of stderr is JSON: log records, Python warnings, uncaught
exceptions of any thread, and raw writes of this process or a child (a C library, a tracker)."""

import json
import subprocess
import sys

SCRIPT = """
import logging, os, subprocess, sys, threading, warnings
from transport.service.logs import configure_logging, json_stderr
json_stderr()
configure_logging(logging.INFO, json_lines=True)
logging.getLogger("test").info("a record", extra={"key": "k"})
warnings.warn("a warning", RuntimeWarning)
print("a raw line", file=sys.stderr)
os.write(2, b"a C-level write\\n")
subprocess.run([sys.executable, "-c", "import sys; print('a child', file=sys.stderr)"])
thread = threading.Thread(target=lambda: 1 / 0)
thread.start()
thread.join()
raise ValueError("uncaught")
"""


def test_every_stderr_line_is_json():
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=60, check=False
    )
    assert done.returncode == 1
    records = [json.loads(line) for line in done.stderr.splitlines()]
    messages = " | ".join(r["message"] for r in records)
    for text in ("a record", "a warning", "a raw line", "a C-level write", "a child"):
        assert text in messages
    assert any("ZeroDivisionError" in r["message"] and "exception" in r for r in records)
    assert any("uncaught ValueError" in r["message"] for r in records)
    assert next(r for r in records if r["message"] == "a record")["key"] == "k"
