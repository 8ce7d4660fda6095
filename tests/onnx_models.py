"""Tiny ONNX models in the YOLO output layouts, generated for tests (their outputs are known)."""

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper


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
        helper.make_node(
            "Constant", [], ["zero"], value=helper.make_tensor("zero", TensorProto.FLOAT, [], [0.0])
        ),
        helper.make_node("Mul", ["mean", "zero"], ["nothing"]),
        helper.make_node(
            "Constant",
            [],
            ["rows"],
            value=helper.make_tensor(
                "rows", TensorProto.FLOAT, constant.shape, constant.ravel().tolist()
            ),
        ),
        helper.make_node("Add", ["rows", "nothing"], ["output0"]),
    ]
    graph = helper.make_graph(
        nodes,
        "tiny_yolo",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, 640, 640])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(constant.shape))],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    onnx.checker.check_model(model)
    path = Path(folder) / f"yolo_{layout}_{len(rows)}.onnx"
    onnx.save(model, path)
    return str(path)


def linear_top_view_classifier(folder: Path, weights: np.ndarray, cells: int) -> str:
    """A dock classifier on the (1, 1, cells, cells) top view: scores = flattened view @
    `weights` ((cells * cells, C) logits), so which cells count for which class is known."""
    nodes = [
        helper.make_node("Flatten", ["top_view"], ["flat"], axis=1),
        helper.make_node(
            "Constant",
            [],
            ["weights"],
            value=helper.make_tensor(
                "weights", TensorProto.FLOAT, weights.shape, weights.ravel().tolist()
            ),
        ),
        helper.make_node("MatMul", ["flat", "weights"], ["scores"]),
    ]
    graph = helper.make_graph(
        nodes,
        "top_view_classifier",
        [helper.make_tensor_value_info("top_view", TensorProto.FLOAT, [1, 1, cells, cells])],
        [helper.make_tensor_value_info("scores", TensorProto.FLOAT, [1, weights.shape[1]])],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    onnx.checker.check_model(model)
    path = Path(folder) / f"dock_classifier_{weights.shape[1]}.onnx"
    onnx.save(model, path)
    return str(path)
