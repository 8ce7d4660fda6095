"""Log output: readable lines on a terminal, or one JSON object per line for a log collector
(journald, Loki, Vector), with the fields a record carries beyond its message."""

from __future__ import annotations

import atexit
import json
import logging
import os
import sys
import threading
import time

from transport.wire import strict_json

TEXT_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"
# Attributes every LogRecord has: anything else was passed as `extra` and is a field to keep.
_STANDARD = set(vars(logging.LogRecord("", 0, "", 0, "", (), None))) | {"message", "asctime"}


class JsonFormatter(logging.Formatter):
    """`{"time": s since epoch, "level", "logger", "message", "process", ...extra}`."""

    def format(self, record: logging.LogRecord) -> str:
        entry = {
            "time": record.created,
            "level": record.levelname,
            "logger": record.name,
            "message": record.getMessage(),
            "process": record.process,
        }
        entry.update({k: v for k, v in vars(record).items() if k not in _STANDARD})
        if record.exc_info:
            entry["exception"] = self.formatException(record.exc_info)
        return strict_json.dumps(entry, default=str)


def configure_logging(level: int, json_lines: bool = False) -> None:
    """The root logger's one handler (stderr). Python warnings go through it, and so do uncaught
    exceptions of any thread, one record each (a traceback in the record, not on the terminal)."""
    handler = logging.StreamHandler()
    handler.setFormatter(JsonFormatter() if json_lines else logging.Formatter(TEXT_FORMAT))
    logging.basicConfig(level=level, handlers=[handler], force=True)
    logging.captureWarnings(True)
    sys.excepthook = _log_uncaught
    threading.excepthook = lambda hook: _log_uncaught(
        hook.exc_type, hook.exc_value, hook.exc_traceback, hook.thread
    )


def _log_uncaught(kind, value, traceback, thread=None) -> None:
    where = f" in thread {thread.name}" if thread is not None else ""
    logging.getLogger("slam").critical(
        "uncaught %s%s: %s", kind.__name__, where, value, exc_info=(kind, value, traceback)
    )


def json_stderr() -> None:
    """Every line written to stderr from now on, by this process or any it starts (the
    estimator process, multiprocessing's resource tracker, a C library), reaches the real
    stderr as JSON: lines that are JSON objects as they are, others wrapped in a record of the
    logger "stderr". Undone at exit, after the last line is through."""
    read_end, write_end = os.pipe()
    real = os.dup(2)
    os.dup2(write_end, 2)
    os.close(write_end)
    relay = threading.Thread(target=_relay_stderr, args=(read_end, real), daemon=True)
    relay.start()

    def restore() -> None:
        sys.stderr.flush()
        os.dup2(real, 2)  # the pipe's last writer here: the relay sees its end
        relay.join(timeout=2.0)

    atexit.register(restore)


def _relay_stderr(read_end: int, real: int) -> None:
    with os.fdopen(read_end, "rb") as pipe, os.fdopen(real, "wb", buffering=0) as out:
        for raw in pipe:
            line = raw.rstrip(b"\n")
            if not line:
                continue
            if not _is_json_object(line):
                record = {
                    "time": time.time(),
                    "level": "WARNING",
                    "logger": "stderr",
                    "message": line.decode("utf-8", "replace"),
                    "process": os.getpid(),
                }
                line = strict_json.dumps(record).encode()
            out.write(line + b"\n")


def _is_json_object(line: bytes) -> bool:
    if not line.startswith(b"{"):
        return False
    try:
        return isinstance(json.loads(line), dict)
    except ValueError:
        return False
