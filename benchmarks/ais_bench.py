"""AIS benchmark: the front-end's decode rate on the real GPSD capture beside pyais's own stream
decoder in the same process (the baseline: what is left is reassembly bookkeeping, counting and
the conversion to reports), and the identities on the harbor-ais scenario with the estimator's
loop time beside the same run without its transponders.

Run: `taskset -c 0 .venv/bin/python -m benchmarks.ais_bench`. Writes benchmarks/results/ais.md.
"""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path

from pyais.stream import IterMessages

from frontends.ais import AisDecoder
from frontends.sim.scoring import identity_samples
from frontends.sim.simulator import Simulator
from slam.estimator import Estimator
from slam.measurements import FeatureArray
from tests.shared_data import SHARED_DATA
from transport.service.configfile import load_vessel
from transport.tools.simulate import load_scenario

RESULTS = Path(__file__).resolve().parent / "results" / "ais.md"
CAPTURE = SHARED_DATA / "nmea" / "ais-nmea-type6-fid55.log"
REPEATS = 20


def _best_of(runs: int, work) -> float:
    best = float("inf")
    for _ in range(runs):
        started = time.perf_counter()
        work()
        best = min(best, time.perf_counter() - started)
    return best


def decode_rates(lines: list[str]) -> tuple[int, float, float]:
    """Messages in `lines`, and messages per second: asv-slam's decoder, pyais's stream."""
    messages = sum(1 for _ in IterMessages.from_strings(lines))

    def ours() -> None:
        decoder = AisDecoder(clock=lambda: 0.0)
        for line in lines:
            decoder.feed(line)

    def theirs() -> None:
        for message in IterMessages.from_strings(lines):
            message.decode().asdict()

    return messages, messages / _best_of(3, ours), messages / _best_of(3, theirs)


def identities(with_ais: bool) -> tuple[Counter, float]:
    """Identity samples of harbor-ais (right / wrong / none, for transmitting and silent
    vessels), and the estimator's loop time."""
    scenario = load_scenario("harbor-ais")
    if not with_ais:
        scenario = scenario.model_copy(update={"ais": type(scenario.ais)()})
    config = load_vessel(scenario.vessel)
    run = Simulator(scenario, config).run()
    estimator, counts, next_sample, spent = Estimator(config), Counter(), 0.0, 0.0
    for measurement, arrival in zip(run.measurements, run.arrivals, strict=True):
        started = time.perf_counter()
        estimator.add(measurement, received_at=arrival)
        spent += time.perf_counter() - started
        if not isinstance(measurement, FeatureArray) or estimator.local_frame is None:
            continue
        if estimator.now >= next_sample:
            next_sample = estimator.now + 1.0
            for sample in identity_samples(estimator, run):
                kind = "transmitting" if sample.expected is not None else "silent"
                if sample.got is None:
                    verdict = "none"
                else:
                    verdict = "right" if sample.got == sample.expected else "wrong"
                counts[kind, verdict] += 1
    return counts, spent


def _share(counts: Counter, kind: str, verdict: str) -> str:
    total = sum(n for (k, _), n in counts.items() if k == kind)
    return f"{100 * counts[kind, verdict] / max(total, 1):.1f}% ({counts[kind, verdict]}/{total})"


def main() -> None:
    lines = CAPTURE.read_text(encoding="ascii").splitlines() * REPEATS
    messages, ours, theirs = decode_rates(lines)
    counts, with_ais = identities(True)
    _, without = identities(False)
    text = [
        "# AIS",
        "",
        "Command: `taskset -c 0 .venv/bin/python -m benchmarks.ais_bench` (one core).",
        "",
        "## Decoding",
        "",
        f"The real GPSD capture (`../shared/data/nmea/ais-nmea-type6-fid55.log`) {REPEATS} "
        f"times over: {len(lines)} lines, {messages} messages. Best of three. pyais's stream "
        "decoder is the baseline in the same process (it reassembles and decodes; asv-slam's "
        "decoder also checks checksums, counts every message and refusal by kind and converts "
        "to reports with units and not-available values).",
        "",
        "| decoder | messages/s |",
        "|---|---|",
        f"| asv-slam (`frontends.ais.AisDecoder.feed`) | {ours:,.0f} |",
        f"| pyais `IterMessages` + `decode().asdict()` | {theirs:,.0f} |",
        "",
        "A harbor's receiver hears tens of messages a second; either is three orders of "
        "magnitude faster.",
        "",
        "## Identities (harbor-ais)",
        "",
        "The scenario (docs/ais.md): a crossing ship and a moored boat that transmit, a moored "
        "boat without AIS, a launch transmitting 50 m off, a ship beyond the sensors. Sampled "
        "once a second: each mapped vessel, its true object, and the MMSI AIS gave it.",
        "",
        "| vessels | right MMSI | wrong MMSI | none |",
        "|---|---|---|---|",
        f"| transmitting (honestly) | {_share(counts, 'transmitting', 'right')} | "
        f"{_share(counts, 'transmitting', 'wrong')} | {_share(counts, 'transmitting', 'none')} |",
        f"| silent or lying | - | {_share(counts, 'silent', 'wrong')} | "
        f"{_share(counts, 'silent', 'none')} |",
        "",
        f"Estimator loop: {with_ais:.1f} s with AIS, {without:.1f} s for the same run with its "
        "transponders removed (the baseline, same process; times on this shared machine vary "
        "by up to 1.5x from run to run).",
        "",
    ]
    RESULTS.write_text("\n".join(text))
    print(RESULTS.read_text())


if __name__ == "__main__":
    main()
