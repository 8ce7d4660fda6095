"""The one intake: what becomes of a measurement when it arrives, and the ledger of decisions.

`admit` is the whole arrival decision (well-formed, expected by this vessel, not from the future,
not too old to be put in order); the estimator and the live map beside it both call it, so they
decide alike on the same arrival sequence. `Ledger` keeps every decision and the counts that
status reports.
"""

from __future__ import annotations

import logging
from collections import Counter, deque
from itertools import islice

from slam.config import SlamConfig
from slam.measurements import Decision, FeatureArray, Measurement
from slam.reorder import Watermark
from slam.sensors import kind_of
from slam.validation import (
    CLOCK_JUMP,
    Refusal,
    check_field_bounds,
    check_scalar,
    check_time,
)

log = logging.getLogger(__name__)


def admit(
    config: SlamConfig, measurement: Measurement, received_at: float | None, clock: Watermark
) -> Refusal | None:
    """None when `measurement` may be buffered, else why not. `received_at` (s since epoch)
    enables the future-stamp check; `clock` knows what is too old to be put in order."""
    try:
        check_scalar("stamp", measurement.stamp)
        check_field_bounds(measurement)
        kind_of(measurement).validate(config, measurement)
        check_time(config, measurement, received_at, clock)
    except Refusal as refusal:
        return refusal
    return None


def decision_for(
    measurement: Measurement, accepted: bool, reason: str, detail: str = "", **extra
) -> Decision:
    kind = kind_of(measurement)
    if isinstance(measurement, FeatureArray):
        extra.setdefault("detector", measurement.detector)
    return Decision(
        measurement.stamp, kind.name, accepted, reason, detail, extra, kind.key_of(measurement)
    )


class Ledger:
    """The decisions taken (the newest `keep` of them; all with None), and counts by kind,
    by refusal reason and by input used (never forgotten)."""

    def __init__(self, keep: int | None = None) -> None:
        # Bounded: a day at 10 Hz GPS is 864,000 "used" decisions.
        self.decisions: deque[Decision] = deque(maxlen=keep)
        self.decided = 0  # decisions taken so far, kept or not
        self.counts: Counter = Counter()
        self.refusals: Counter = Counter()  # reason -> count, kept as refusals happen
        self.inputs_used: Counter = Counter()
        # The estimator's own health, as its sensors see it (gps_rejected_for_s, ...).
        self.health: dict[str, float] = {}

    def refuse(self, measurement: Measurement, refusal: Refusal, **extra) -> Decision:
        if refusal.field is not None:
            extra.setdefault("field", refusal.field)
        decision = decision_for(measurement, False, refusal.reason, refusal.detail, **extra)
        self._record(decision)
        self.refusals[refusal.reason] += 1
        self.counts[f"{decision.kind}_refused"] += 1
        log.info("refused %s at %.3f: %s", decision.kind, measurement.stamp, refusal)
        return decision

    def accept(self, measurement: Measurement, **extra) -> None:
        kind = kind_of(measurement)
        self.use(kind.name)
        if kind.logs_use:
            self._record(decision_for(measurement, True, "used", **extra))

    def _record(self, decision: Decision) -> None:
        self.decisions.append(decision)
        self.decided += 1

    def since(self, taken: int) -> list[Decision]:
        """The decisions after the first `taken` ones, as far as they are still kept."""
        missing = min(self.decided - taken, len(self.decisions))
        # From the newest end: the status report asks after every step, of 100,000 kept.
        return list(islice(reversed(self.decisions), max(missing, 0)))[::-1]

    def use(self, input_name: str) -> None:
        """An input contributed to the estimate (a measurement, or a part of one)."""
        self.counts[f"{input_name}_used"] += 1
        self.inputs_used[input_name] += 1

    def summary(self) -> dict:
        """The inputs used so far (and the mode they make), counts and refusal reasons."""
        used = sorted(k for k, v in self.inputs_used.items() if v)
        return {
            "inputs_used": used,
            "mode": "+".join(used) or "none",
            "counts": dict(self.counts),
            "refusals": dict(self.refusals),
            "health": dict(self.health),
        }

    def clock_jump(self, old: float, new: float) -> None:
        """The measurements' clock moved ahead for good (`slam.reorder.Watermark`)."""
        self.counts["clock_jumps"] += 1
        detail = f"capture times jumped {new - old:.3f} s ahead (from {old:.3f} to {new:.3f})"
        log.warning("clock jump: %s", detail)
        self.failure(new, CLOCK_JUMP, detail)

    def failure(self, stamp: float, reason: str, detail: str) -> None:
        """Something that was no one measurement's fault (an update that could not be solved)."""
        self._record(Decision(stamp, "estimator", False, reason, detail, {}, None))
        self.refusals[reason] += 1
