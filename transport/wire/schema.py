"""Wire schema: one typed, validated message per measurement kind, JSON on the wire and in
recordings, generated from the measurement dataclasses' fields (`slam.measurements.spec`) and
the kind registry (`slam.sensors.KINDS`), so a new kind needs no code here.

Every message carries `schema` (its name and version, e.g. "asv.gps_fix/1"). Times are `stamp`:
capture time in seconds since the Unix epoch (float64). Vectors are lists, covariances row-major
nested lists. Decoding validates types, ranges, shapes and finiteness and names the offending
field. A kind with `batch` (IMU samples) carries many measurements of one frame in one message:
`frame_id` once, the rest per item under the batch field.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from functools import cache
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    TypeAdapter,
    ValidationError,
    create_model,
)

from slam.measurements import Measurement
from slam.sensors import KINDS, SensorKind, kind_named, kind_of


def _finite(value: float) -> float:
    if not math.isfinite(value):
        raise ValueError("must be a finite number")
    return value


Finite = Annotated[float, AfterValidator(_finite)]
Stamp = Annotated[float, Field(gt=0, lt=4.1e9), AfterValidator(_finite)]  # s since epoch
Vec3 = tuple[Finite, Finite, Finite]
Quat = tuple[Finite, Finite, Finite, Finite]
BATCH_SHARED = ("frame_id",)  # fields a batched message carries once, not per item
MAX_BATCH = 1000
NAME_LENGTH = 64  # most characters in a name (frame, detector, track)


def _square(size: int):
    def check(rows: list[list[float]]) -> list[list[float]]:
        if len(rows) != size or any(len(row) != size for row in rows):
            raise ValueError(f"must be a {size}x{size} matrix")
        return rows

    return AfterValidator(check)


Cov3 = Annotated[list[list[Finite]], _square(3)]
Cov6 = Annotated[list[list[Finite]], _square(6)]


class Message(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class StrictMessage(Message):
    """An input message: strict types on decode, so a bool or a numeric string is refused where
    a number belongs and a number or string where a bool does (JSON arrays still read as
    tuples). Built from the project's own dataclasses, it is validated laxly (numpy's lists)."""

    model_config = ConfigDict(strict=True)


# ---------------------------------------------------------------- generated from the dataclasses


def _array_type(shape: tuple[int, ...]) -> Any:
    if len(shape) == 1:
        return tuple[(Finite,) * shape[0]]
    return Annotated[list[list[Finite]], _square(shape[0])]


def _wire_type(hint: Any, shape: tuple[int, ...] | None) -> Any:
    if hint is np.ndarray:
        return _array_type(shape)
    if hint is float:
        return Finite
    if typing.get_origin(hint) is tuple:  # tuple[Item, ...]: a list of nested messages
        return list[item_model(typing.get_args(hint)[0])]
    return hint


def _field(name: str, hint: Any, field: dataclasses.Field) -> tuple[Any, Any]:
    """One dataclass field -> (annotation, pydantic Field) of its wire model."""
    options = dict(field.metadata.get("spec", {}))
    shape = options.pop("shape", None)
    arguments = [a for a in typing.get_args(hint) if a is not type(None)]
    optional = isinstance(hint, types.UnionType) and type(None) in typing.get_args(hint)
    base = arguments[0] if optional else hint
    annotation = Stamp if name == "stamp" else _wire_type(base, shape)
    if base is str:
        options = {"min_length": 1, "max_length": NAME_LENGTH, **options}
    if field.default is not dataclasses.MISSING:
        default = field.default
    else:
        default = None if optional else ...
    if optional:
        annotation = annotation | None
    return annotation, Field(default, **options)


def _fields(cls: type, skip: tuple[str, ...] = ()) -> dict[str, tuple[Any, Any]]:
    hints = typing.get_type_hints(cls)
    return {
        f.name: _field(f.name, hints[f.name], f)
        for f in dataclasses.fields(cls)
        if f.name not in skip
    }


@cache
def item_model(cls: type) -> type[Message]:
    """The wire model of a nested dataclass (a feature in a feature array)."""
    return create_model(f"{cls.__name__}Msg", __base__=StrictMessage, **_fields(cls))


def _schema_field(schema: str) -> tuple[Any, Any]:
    return Literal[schema], Field(schema, alias="schema")


@cache
def message_model(kind: SensorKind) -> type[Message]:
    """The wire message of a measurement kind (a batch of them, for a batched kind)."""
    cls = kind.measurement
    if kind.batch is None:
        fields = _fields(cls)
    else:
        shared = {name: spec for name, spec in _fields(cls).items() if name in BATCH_SHARED}
        item_fields = _fields(cls, BATCH_SHARED)
        item = create_model(f"{cls.__name__}Item", __base__=StrictMessage, **item_fields)
        batch = (list[item], Field(min_length=1, max_length=MAX_BATCH))
        fields = {**shared, kind.batch: batch}
    name = f"{cls.__name__}{'Batch' if kind.batch else ''}Msg"
    schema = _schema_field(kind.schema)
    model = create_model(name, __base__=StrictMessage, schema_=schema, **fields)
    model.__doc__ = cls.__doc__
    return model


_BY_SCHEMA = {kind.schema: kind for kind in KINDS}
_MODELS = tuple(message_model(kind) for kind in KINDS)
InputMessage = Annotated[typing.Union[_MODELS], Field(discriminator="schema_")]  # noqa: UP007
_INPUT = TypeAdapter(InputMessage)
INPUT_SCHEMAS = tuple(_BY_SCHEMA)


class _RecordedLine(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)
    key: str | None = None  # the key it came in on, under the vessel's prefix
    received: Finite  # s since epoch
    message: InputMessage


_RECORDED = TypeAdapter(_RecordedLine)
FeatureArrayMsg = message_model(kind_named("features"))
ImuBatchMsg = message_model(kind_named("imu"))


class SchemaError(ValueError):
    """A payload that is not a valid message; `field` names the first offending one."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field


def decode_input(payload: bytes | str) -> Message:
    """Validate a JSON payload as one of the input messages, strictly typed."""
    try:
        return _INPUT.validate_json(payload)
    except ValidationError as error:
        raise _schema_error(error) from None


def decode_recorded(line: bytes | str) -> tuple[float, Message]:
    """One recording line (`{"received": s since epoch, "message": {...}}`) -> both, validated
    as strictly as on the wire in one pass."""
    try:
        entry = _RECORDED.validate_json(line)
    except ValidationError as error:
        raise _schema_error(error) from None
    return entry.received, entry.message


def _schema_error(error: ValidationError) -> SchemaError:
    """The first offending field, named as on the wire (the union's tags left out)."""
    first = error.errors()[0]
    location = ".".join(str(p) for p in first["loc"] if p not in INPUT_SCHEMAS) or "message"
    if first["type"] in ("union_tag_invalid", "union_tag_not_found"):
        location = "schema"
    message = first["msg"].replace("'schema_' | ", "")
    return SchemaError(location.replace("schema_", "schema"), message)


def encode(message: Message) -> str:
    return message.model_dump_json(by_alias=True, exclude_none=True)


def kind_of_message(message: Message) -> SensorKind:
    return _BY_SCHEMA[message.schema_]


@cache
def _conversions(cls: type) -> tuple[frozenset, dict]:
    """Which fields of `cls` are arrays, and which hold nested dataclasses (by item type)."""
    hints = typing.get_type_hints(cls)
    arrays = frozenset(
        name for name, hint in hints.items() if np.ndarray in (hint, *typing.get_args(hint))
    )
    nested = {
        name: typing.get_args(hint)[0]
        for name, hint in hints.items()
        if typing.get_origin(hint) is tuple
    }
    return arrays, nested


def _to_value(cls: type, values: dict) -> Any:
    """Wire values (by field name) -> the dataclass, arrays as float64 numpy arrays."""
    arrays, nested = _conversions(cls)
    values.pop("schema_", None)
    for name, value in values.items():
        if value is None:
            continue
        if name in arrays:
            values[name] = np.asarray(value, dtype=float)
        elif name in nested:
            values[name] = tuple(_to_value(nested[name], dict(v)) for v in value)
    return cls(**values)


def to_measurements(message: Message) -> list[Measurement]:
    """Wire message -> estimator measurements (a batch becomes several)."""
    kind = kind_of_message(message)
    values = dict(message)
    if kind.batch is None:
        return [_to_value(kind.measurement, values)]
    shared = {name: values[name] for name in BATCH_SHARED}
    return [_to_value(kind.measurement, {**shared, **dict(item)}) for item in values[kind.batch]]


def _to_wire(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if dataclasses.is_dataclass(value):
        return _wire_dict(value)
    if isinstance(value, tuple):
        return [_to_wire(v) for v in value]
    return value


def _wire_dict(value: Any) -> dict:
    """A dataclass's fields as wire values, by alias where the schema names one."""
    out = {}
    for f in dataclasses.fields(value):
        item = getattr(value, f.name)
        if item is not None:
            out[f.metadata.get("spec", {}).get("alias", f.name)] = _to_wire(item)
    return out


def from_measurement(measurement: Measurement) -> Message:
    """Estimator measurement -> wire message (one per batch, for a batched kind)."""
    return from_measurements([measurement])


def from_measurements(measurements: list[Measurement]) -> Message:
    """Measurements of one kind -> one message: a batch (same frame) for a batched kind, else
    exactly one measurement."""
    kind = kind_of(measurements[0])
    model = message_model(kind)
    if kind.batch is None:
        if len(measurements) != 1:
            raise ValueError(f"{kind.name} measurements travel one per message")
        return model.model_validate(_wire_dict(measurements[0]), strict=False)
    items = [_wire_dict(m) for m in measurements]
    shared = {name: items[0][name] for name in BATCH_SHARED}
    batch = [{k: v for k, v in item.items() if k not in BATCH_SHARED} for item in items]
    return model.model_validate({**shared, kind.batch: batch}, strict=False)


def capture_stamp(message: Message) -> float:
    """A message's capture time (s since epoch); a batch's is its newest item's."""
    stamp = getattr(message, "stamp", None)
    if stamp is not None:
        return float(stamp)
    return max(float(item.stamp) for item in getattr(message, kind_of_message(message).batch))


def key_for(message: Message) -> str:
    """Key suffix under the vessel prefix, e.g. 'sensors/gps' or 'features/lidar_docks'."""
    return kind_of_message(message).key_of(message)


class PoseMsg(Message):
    """The vessel's pose (`<prefix>/slam/pose`): base_link in map (ENU at the datum).

    covariance: 6x6, order x y z rx ry rz, position in map axes, rotation about map axes.
    propagated: true when IMU-propagated past the newest keyframe (`keyframe_stamp`).
    """

    schema_: Literal["asv.pose/1"] = Field("asv.pose/1", alias="schema")
    stamp: Stamp
    frame_id: str = "map"
    position: Vec3
    quaternion_xyzw: Quat
    velocity: Vec3
    covariance: Cov6
    keyframe: int
    keyframe_stamp: Stamp
    propagated: bool
    wgs84: dict | None = None  # latitude_deg, longitude_deg, altitude_m
    utm: dict | None = None  # epsg, zone, easting, northing, altitude


class DiagnosticMsg(Message):
    """A refused input (`<prefix>/slam/diagnostics`). `stamp` is the receive time."""

    schema_: Literal["asv.diagnostic/1"] = Field("asv.diagnostic/1", alias="schema")
    stamp: Stamp
    key: str
    reason: str
    field: str | None = None
    detail: str
    capture_stamp: float | None = None
