"""Tiny ONNX models in the YOLO output layouts and the dock model's, generated for tests (their
outputs are known)."""

import json
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper

from frontends.dock_model import DESCRIPTOR


def constant_yolo(folder: Path, rows: np.ndarray, layout: str = "v5") -> str:
    """A model whose output is `rows` ((N, 5 + C): cx, cy, w, h, objectness, class scores, in
    640x640 letterbox pixels) in the given layout, made to depend on the input (its mean times
    zero is added) so the real input path runs."""
    if layout == "v5":
        constant = rows[None]  # (1, N, 5 + C)
    else:  # v8: no objectness, (1, 4 + C, N)
        v8 = np.column_stack([rows[:, :4], rows[:, 5:] * rows[:, 4:5]])
        constant = v8.T[None]
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["mean"], keepdims=0),
        _constant("zero", np.zeros(())),
        helper.make_node("Mul", ["mean", "zero"], ["nothing"]),
        _constant("rows", constant),
        helper.make_node("Add", ["rows", "nothing"], ["output0"]),
    ]
    inputs = {"images": [1, 3, 640, 640]}
    outputs = {"output0": list(constant.shape)}
    return _save(nodes, inputs, outputs, Path(folder) / f"yolo_{layout}_{len(rows)}.onnx")


def _constant(name: str, value: np.ndarray):
    tensor = helper.make_tensor(name, TensorProto.FLOAT, value.shape, value.ravel().tolist())
    return helper.make_node("Constant", [], [name], value=tensor)


def _save(nodes, inputs: dict, outputs: dict, path: Path) -> str:
    """A float32 graph of `nodes` with the named input and output shapes, checked and saved."""
    graph = helper.make_graph(
        nodes,
        path.stem,
        [helper.make_tensor_value_info(n, TensorProto.FLOAT, s) for n, s in inputs.items()],
        [helper.make_tensor_value_info(n, TensorProto.FLOAT, s) for n, s in outputs.items()],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    onnx.checker.check_model(model)
    onnx.save(model, path)
    return str(path)


def linear_dock_model(
    folder: Path,
    weights: np.ndarray,
    footprint: np.ndarray,
    classes: list[str],
    covariance: np.ndarray,
    meta: dict | None = None,
) -> str:
    """A dock model in the shipped layout (frontends.dock_model): probabilities =
    softmax(features @ `weights`) over `classes`, and the constant `footprint` (6,) made to
    depend on the input; every class's centre covariance is `covariance` (2x2). `meta`
    overrides the metadata (to make it wrong)."""
    nodes = [
        _constant("weights", weights),
        helper.make_node("MatMul", ["features", "weights"], ["scores"]),
        helper.make_node("Softmax", ["scores"], ["probabilities"], axis=1),
        helper.make_node("ReduceMean", ["features"], ["mean"], keepdims=1, axes=[1]),
        _constant("zero", np.zeros((1, 1))),
        helper.make_node("Mul", ["mean", "zero"], ["nothing"]),
        _constant("constant", footprint[None]),
        helper.make_node("Add", ["constant", "nothing"], ["footprint"]),
    ]
    inputs = {"features": [1, weights.shape[0]]}
    outputs = {"probabilities": [1, len(classes)], "footprint": [1, 6]}
    path = Path(folder) / f"docks_{len(list(Path(folder).glob('docks_*.onnx')))}.onnx"
    _save(nodes, inputs, outputs, path)
    model = onnx.load(path)
    properties = {
        "descriptor": DESCRIPTOR,
        "classes": json.dumps(classes),
        "cells": "32",
        "cell": "1.0",
        "covariances": json.dumps({name: covariance.tolist() for name in classes}),
        **(meta or {}),
    }
    helper.set_model_props(model, properties)
    onnx.save(model, path)
    return str(path)
