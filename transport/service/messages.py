"""What the daemon's two processes say to each other (pickled over multiprocessing queues)."""

from __future__ import annotations

from dataclasses import dataclass

from slam.live import EstimatorSnapshot
from slam.measurements import Decision, Measurement

# ---------------------------------------------------------------- to the estimator process


@dataclass(frozen=True)
class Inputs:
    """The measurements of one admitted wire message, received at `received` (s since epoch)."""

    measurements: list[Measurement]
    received: float


@dataclass(frozen=True)
class Query:
    """A query only the estimator can answer ("map" with the trajectory or graph, "graph")."""

    request: int
    kind: str
    parameters: dict


@dataclass(frozen=True)
class Stop:
    """Apply everything received, report, and end."""


# ---------------------------------------------------------------- from the estimator process


@dataclass(frozen=True)
class Recovered:
    """The recording replayed: `messages` of it (the last `replayed` of them after the
    checkpoint it started from), the results, what the reorder lag holds."""

    messages: int
    snapshot: EstimatorSnapshot
    pending: list[Measurement]
    replayed: int


@dataclass(frozen=True)
class Results:
    """The latest results; `consumed`: wire messages taken in; `timings_ms`: percentiles of the
    estimator process's recent iSAM2 updates ("update") and snapshots taken ("snapshot")."""

    snapshot: EstimatorSnapshot
    consumed: int
    timings_ms: dict[str, dict]


@dataclass(frozen=True)
class Refusals:
    decisions: list[Decision]


@dataclass(frozen=True)
class Reply:
    request: int
    payload: str  # JSON


@dataclass(frozen=True)
class Stopped:
    consumed: int


@dataclass(frozen=True)
class Failed:
    error: str


ToEstimator = Inputs | Query | Stop
FromEstimator = Recovered | Results | Refusals | Reply | Stopped | Failed
