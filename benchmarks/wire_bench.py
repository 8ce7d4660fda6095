"""Wire benchmark: decoding a recording and converting its messages into measurements, beside
decoding alone (the in-process baseline: what pydantic's validation costs without our part).

Run: `taskset -c 0 .venv/bin/python -m benchmarks.wire_bench` (prints; nothing written).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from tests.factories import scenario, simulate
from transport.wire.recording import read_messages, write_measurements
from transport.wire.schema import to_measurements

PASSES = 3


def _per_measurement(path: Path, convert: bool, measurements: int) -> float:
    started = time.perf_counter()
    for _ in range(PASSES):
        for _, message in read_messages(path):
            if convert:
                to_measurements(message)
    return (time.perf_counter() - started) * 1e6 / (PASSES * measurements)


def main() -> None:
    run = simulate(scenario(legs=scenario().legs[:3]))
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "recording.jsonl"
        write_measurements(path, "nautilus", run.measurements)
        count = len(run.measurements)
        decode = _per_measurement(path, False, count)
        both = _per_measurement(path, True, count)
    print(f"{count} measurements, {PASSES} passes")
    print(f"decode only: {decode:.1f} us per measurement")
    print(f"decode + convert: {both:.1f} us per measurement ({both - decode:.1f} us converting)")


if __name__ == "__main__":
    main()
