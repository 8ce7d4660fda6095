"""Checkpoints of the estimator: a restart loads the newest good one and replays only what was
recorded after it, so recovery takes the time of the stretch since, not of the whole mission.

A checkpoint is the pickled estimator (the graph as its factors and recipes at iSAM2's
linearization point, slam.graph; the landmark book, the sensors' state, the reorder buffer) and
how many recorded messages it had taken. It is written to a temporary file, synced and renamed
into place, so a crash leaves the previous one whole; a torn, corrupt or foreign one (its
checksum, or the configuration or the estimator's code it was made with, differs) is passed
over for the one before, and without any the whole recording is replayed. Only the daemon's
own data folder is read: unpickling runs code, so a checkpoint is trusted as the recording is.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import pickle
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import slam
from slam.config import SlamConfig
from slam.estimator import Estimator
from transport.wire import strict_json

log = logging.getLogger(__name__)

MAGIC = b"asv-slam checkpoint 1\n"
GLOB = "checkpoint-*.pkl"


@dataclass
class Checkpoint:
    estimator: Estimator
    taken: int  # recorded messages (from the first segment's first) the estimator had taken
    path: Path


def config_digest(config: SlamConfig) -> str:
    """Of the estimator's sections only: the service's own (ports, rates) do not change it."""
    estimator_sections = set(SlamConfig.model_fields)
    return hashlib.sha256(config.model_dump_json(include=estimator_sections).encode()).hexdigest()


@cache
def code_digest() -> str:
    """Of the estimator's source: a checkpoint pickled by other code may not mean the same."""
    digest = hashlib.sha256()
    for source in sorted(Path(slam.__file__).parent.rglob("*.py")):
        digest.update(source.read_bytes())
    return digest.hexdigest()


def write_checkpoint(data_dir: Path, estimator: Estimator, taken: int, keep: int = 2) -> Path:
    """Write one atomically; keep the newest `keep`."""
    payload = pickle.dumps(estimator, protocol=pickle.HIGHEST_PROTOCOL)
    header = {
        "taken": taken,
        "sha256": hashlib.sha256(payload).hexdigest(),
        "config": config_digest(estimator.config),
        "code": code_digest(),
        "keyframes": estimator.num_keyframes,
    }
    path = data_dir / f"checkpoint-{taken:012d}.pkl"
    partial = path.with_suffix(".partial")
    with partial.open("wb") as file:
        file.write(MAGIC + strict_json.dumps(header).encode() + b"\n" + payload)
        file.flush()
        os.fsync(file.fileno())
    os.replace(partial, path)
    _sync_folder(data_dir)
    for old in checkpoint_paths(data_dir)[:-keep]:
        old.unlink(missing_ok=True)
    return path


def checkpoint_paths(data_dir: Path) -> list[Path]:
    """Oldest first (the names sort by the messages taken)."""
    return sorted(data_dir.glob(GLOB))


def load_checkpoint(data_dir: Path, config: SlamConfig, recorded: int) -> Checkpoint | None:
    """The newest usable checkpoint for `config` of at most `recorded` messages, or None."""
    for path in reversed(checkpoint_paths(data_dir)):
        try:
            return _load(path, config, recorded)
        except Exception as error:  # unpickling can raise anything: then the one before
            log.warning("checkpoint %s not used (%s): trying the one before", path.name, error)
    return None


def _load(path: Path, config: SlamConfig, recorded: int) -> Checkpoint:
    data = path.read_bytes()
    if not data.startswith(MAGIC):
        raise ValueError("not a checkpoint")
    header_line, _, payload = data[len(MAGIC) :].partition(b"\n")
    header = json.loads(header_line)
    if hashlib.sha256(payload).hexdigest() != header["sha256"]:
        raise ValueError("torn or corrupt: checksum differs")
    if header["config"] != config_digest(config):
        raise ValueError("made with another configuration")
    if header["code"] != code_digest():
        raise ValueError("made by another version of the estimator")
    if header["taken"] > recorded:
        raise ValueError(f"past the recording ({header['taken']} > {recorded} messages)")
    estimator = pickle.loads(payload)
    if not isinstance(estimator, Estimator):
        raise ValueError("holds no estimator")
    return Checkpoint(estimator, int(header["taken"]), path)


def _sync_folder(folder: Path) -> None:
    descriptor = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)
