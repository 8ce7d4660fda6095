"""Benchmarks; each module writes its results/ file. Shared helpers only here."""

from pathlib import Path


def resident_mb(pid: int | str = "self") -> float:
    """A process's resident memory (VmRSS), MB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS"):
            return int(line.split()[1]) / 1024
    return float("nan")
