"""Vessel configs from TOML files in configs/vessels/ (the only place config touches the disk)."""

from __future__ import annotations

import tomllib
from pathlib import Path

import tomli_w
from pydantic import BaseModel, ValidationError

from slam.errors import ConfigError
from transport.service.config import ServiceConfig

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"


def load_model(path: Path, model: type[BaseModel]) -> BaseModel:
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{path}: invalid TOML: {error}") from None
    try:
        return model.model_validate(data)
    except ValidationError as error:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in error.errors()
        )
        raise ConfigError(f"{path}: {problems}") from None


def load_vessel(path_or_name: str | Path) -> ServiceConfig:
    """A vessel config by file path, or by name from configs/vessels/."""
    path = Path(path_or_name)
    if not path.suffix:
        path = CONFIG_DIR / "vessels" / f"{path_or_name}.toml"
    return load_model(path, ServiceConfig)


def dump_toml(model: BaseModel) -> str:
    return tomli_w.dumps(model.model_dump(mode="json", exclude_none=True))
