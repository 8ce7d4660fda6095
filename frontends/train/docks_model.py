"""Train the learned dock model and export it to ONNX (frontends/models/docks.onnx).

Two scikit-learn models on the cluster descriptor (frontends.dock_model.describe): a classifier
(dock_t, dock_u, dock_l, dock_straight or none) and a footprint regressor trained on the dock
clusters (centre offset in the cluster frame, log length, log width and the doubled yaw as a
cosine and sine). Both are converted with skl2onnx into one ONNX graph with one input and two
outputs, checked against scikit-learn's own output on the test set, and given the metadata the
detector reads: the descriptor's name, the classes, the grid, and per-class covariances of the
footprint centre's residuals on a calibration split (scenes not fitted).

Run: `python -m frontends.train.docks_model --data build/docks` (after
`python -m frontends.train.docks_data`); needs the `train` extra (scikit-learn, skl2onnx)."""

from __future__ import annotations

import argparse
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from frontends.dock_model import DESCRIPTOR, FOOTPRINT, NO_DOCK, SHIPPED_MODEL, describe
from frontends.train.docks_data import footprint_target, unpack_clusters

log = logging.getLogger(__name__)

CALIBRATION_SHARE = 0.15  # of the training scenes, held out of the fit for covariances


CELLS, CELL = 32, 1.25  # the descriptor's grids: 40 m square


@dataclass
class Split:
    """Descriptors, labels and footprint targets (cluster frame) of a set of clusters."""

    features: np.ndarray
    labels: np.ndarray
    footprints: np.ndarray
    kinds: np.ndarray
    sigmas: np.ndarray

    @classmethod
    def load(cls, path: Path) -> Split:
        data = dict(np.load(path))
        return cls.of(data, unpack_clusters(data), np.ones(len(data["labels"]), bool))

    @classmethod
    def of(cls, data: dict, clusters: list, keep: np.ndarray) -> Split:
        """The clusters of a data set (`docks_data.build`) that `keep` marks."""
        picked = np.flatnonzero(keep)
        features = np.array(
            [
                describe(
                    clusters[k],
                    str(data["rule_classes"][k]),
                    max(float(data["sigmas"][k]), 0.05),
                    CELLS,
                    CELL,
                )
                for k in picked
            ],
            dtype=np.float32,
        )
        footprints = np.array(
            [
                footprint_target(clusters[k], data["footprints"][k])
                if data["labels"][k] != NO_DOCK
                else np.zeros(len(FOOTPRINT))
                for k in picked
            ]
        ).reshape(-1, len(FOOTPRINT))
        return cls(
            features, data["labels"][keep], footprints, data["kinds"][keep], data["sigmas"][keep]
        )

    @property
    def docks(self) -> np.ndarray:
        return self.labels != NO_DOCK


def classifiers(seed: int = 0) -> dict:
    from sklearn.ensemble import HistGradientBoostingClassifier
    from sklearn.neural_network import MLPClassifier
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    return {
        "gradient boosting": HistGradientBoostingClassifier(
            max_iter=300, learning_rate=0.1, max_leaf_nodes=31, random_state=seed
        ),
        "gradient boosting, classes balanced": HistGradientBoostingClassifier(
            max_iter=300,
            learning_rate=0.1,
            max_leaf_nodes=31,
            class_weight="balanced",
            random_state=seed,
        ),
        "MLP 256-64": make_pipeline(
            StandardScaler(),
            MLPClassifier(
                (256, 64), alpha=1e-3, max_iter=200, early_stopping=True, random_state=seed
            ),
        ),
    }


def regressor(seed: int = 0):
    """Gradient boosting per footprint output, on absolute error: most dock clusters are a few
    faces of a far dock whose centre is metres off any guess, and a squared loss fitted to them
    moved the well-seen docks' centres away from their box centres."""
    from sklearn.ensemble import HistGradientBoostingRegressor
    from sklearn.multioutput import MultiOutputRegressor

    return MultiOutputRegressor(
        HistGradientBoostingRegressor(loss="absolute_error", max_iter=200, random_state=seed)
    )


def centre_errors(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return np.linalg.norm(predicted[:, :2] - truth[:, :2], axis=1)


def residual_covariances(
    classes: np.ndarray, predicted: np.ndarray, split: Split
) -> dict[str, list]:
    """Per class, the covariance of the centre's residual (cluster frame) on dock clusters
    of `split` that were so classified; `none` gets that of all docks."""
    docks = split.docks
    residual = split.footprints[docks, :2] - predicted[docks, :2]
    result = {NO_DOCK: np.cov(residual.T).tolist()}
    for name in classes:
        if name == NO_DOCK:
            continue
        mine = split.labels[docks] == name
        result[str(name)] = np.cov(residual[mine].T).tolist()
    return result


def export(classifier, footprint, width: int, covariances: dict, path: Path) -> None:
    """One ONNX graph: input `features`, outputs `probabilities` and `footprint`."""
    import onnx
    from skl2onnx import convert_sklearn
    from skl2onnx.common.data_types import FloatTensorType

    inputs = [("features", FloatTensorType([None, width]))]
    first = convert_sklearn(
        classifier,
        initial_types=inputs,
        options={id(classifier): {"zipmap": False}},
        target_opset={"": 17, "ai.onnx.ml": 3},
    )
    second = convert_sklearn(
        footprint, initial_types=inputs, target_opset={"": 17, "ai.onnx.ml": 3}
    )
    second = onnx.compose.add_prefix(second, "footprint_", rename_inputs=False)
    graph = onnx.helper.make_graph(
        list(first.graph.node)
        + list(second.graph.node)
        + [
            # skl2onnx's regressors may flatten their outputs to (N * 6, 1).
            onnx.helper.make_node(
                "Constant",
                [],
                ["footprint_shape"],
                value=onnx.numpy_helper.from_array(np.array([-1, len(FOOTPRINT)], np.int64)),
            ),
            onnx.helper.make_node(
                "Reshape", [second.graph.output[0].name, "footprint_shape"], ["footprint"]
            ),
        ],
        "docks",
        [first.graph.input[0]],
        [
            next(o for o in first.graph.output if o.name == "probabilities"),
            onnx.helper.make_tensor_value_info(
                "footprint", onnx.TensorProto.FLOAT, [None, len(FOOTPRINT)]
            ),
        ],
        list(first.graph.initializer) + list(second.graph.initializer),
    )
    opsets = {o.domain: o.version for o in [*first.opset_import, *second.opset_import]}
    model = onnx.helper.make_model(
        graph, opset_imports=[onnx.helper.make_opsetid(d, v) for d, v in opsets.items()]
    )
    model.ir_version = first.ir_version
    meta = {
        "descriptor": DESCRIPTOR,
        "classes": json.dumps([str(c) for c in classifier.classes_]),
        "cells": str(CELLS),
        "cell": str(CELL),
        "covariances": json.dumps(covariances),
    }
    onnx.helper.set_model_props(model, meta)
    onnx.checker.check_model(model)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, path)


def check_export(path: Path, classifier, footprint, test: Split) -> tuple[float, float]:
    """Largest difference between onnxruntime's and scikit-learn's outputs on the test set."""
    import onnxruntime

    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    probabilities, regressed = session.run(
        ["probabilities", "footprint"], {"features": test.features}
    )
    return (
        float(np.abs(probabilities - classifier.predict_proba(test.features)).max()),
        float(np.abs(regressed - footprint.predict(test.features)).max()),
    )


def cluster_metrics(classifier, footprint, test: Split) -> dict:
    """Per noise level: cluster class accuracy, distractors rejected, ship sterns rejected,
    and the median footprint centre error of the dock clusters."""
    predicted = classifier.predict(test.features)
    regressed = footprint.predict(test.features)
    errors = centre_errors(regressed, test.footprints)
    rows = {}
    for sigma in np.unique(test.sigmas):
        at = test.sigmas == sigma
        others = (
            at
            & ~test.docks
            & np.isin(
                test.kinds, ["vessel", "breakwater", "sea_wall", "buoy", "debris", "ship_stern"]
            )
        )
        sterns = at & (test.kinds == "ship_stern")
        docks = at & test.docks
        rows[float(sigma)] = {
            "clusters": int(at.sum()),
            "accuracy": float((predicted[at] == test.labels[at]).mean()),
            "dock_class": float((predicted[docks] == test.labels[docks]).mean()),
            "rejected": float((predicted[others] == NO_DOCK).mean()),
            "sterns": f"{int((predicted[sterns] == NO_DOCK).sum())}/{int(sterns.sum())}",
            "centre_median": float(np.median(errors[docks])),
        }
    return rows


MIN_REJECTION = 0.95  # of the calibration clusters that are no dock, called `none`


def choose_classifier(
    fit: Split, held: Split
) -> tuple[object, list[tuple[str, float, float, float]]]:
    """Each candidate fitted; of those that call at least MIN_REJECTION of the calibration
    split's non-docks `none` (a false dock is a false landmark), the one with the best balanced
    accuracy (most clusters are water or distractors: plain accuracy would favour `none`)."""
    from sklearn.metrics import balanced_accuracy_score

    fitted, tried = [], []
    for name, model in classifiers().items():
        started = time.process_time()
        model.fit(fit.features, fit.labels)
        predicted = model.predict(held.features)
        score = float(balanced_accuracy_score(held.labels, predicted))
        rejection = float((predicted[~held.docks] == NO_DOCK).mean())
        tried.append((name, score, rejection, time.process_time() - started))
        log.info("classifier %s: balanced accuracy %.4f, rejection %.4f, %.0f s CPU", *tried[-1])
        fitted.append((rejection >= MIN_REJECTION, score, rejection, model))
    return max(fitted, key=lambda f: f[:3])[3], tried


def model_card(path: Path, data: Path, sizes: dict, tried: list, check: tuple, metrics: dict):
    lines = [
        "# The dock model (docks.onnx)",
        "",
        "What it is: the learned part of the LiDAR dock detector (docs/frontends.md): per "
        "cluster, the class (`dock_t`, `dock_u`, `dock_l`, `dock_straight` or `none`) and the "
        "full footprint (centre, yaw, length, width), from the cluster descriptor "
        f"`{DESCRIPTOR}` ({CELLS} x {CELLS} cells of {CELL} m).",
        "",
        "Made with:",
        "```",
        f"python -m frontends.train.docks_data --out {data}",
        f"python -m frontends.train.docks_model --data {data}",
        "```",
        "Training data: simulated OS1-128 and VLP-16 scans (frontends/train/docks_data.py), seeds "
        "from 0; "
        f"{sizes['fit']} clusters fitted, {sizes['calibration']} on held-out training scenes for "
        "model choice and the centre covariances; test: "
        f"{sizes['test']} clusters of the scenes from seed 1,000,000 (never fitted). Clusters "
        f"by label in the fit: {sizes['labels']}.",
        "",
        "Model choice, on the calibration split: the best balanced accuracy among the "
        f"classifiers that call at least {MIN_REJECTION:.0%} of what is no dock `none`:",
        "",
        "| classifier | balanced accuracy | not docks called none | fit s CPU |",
        "|---|---|---|---|",
        *[
            f"| {name} | {score:.4f} | {100 * rejection:.1f}% | {cpu:.0f} |"
            for name, score, rejection, cpu in tried
        ],
        "",
        "Footprint: gradient boosting on absolute error, one model per output, on the dock "
        "clusters.",
        f"Exported with skl2onnx; onnxruntime against scikit-learn on the test set: largest "
        f"difference {check[0]:.1e} in a probability, {check[1]:.1e} in a footprint output.",
        "",
        "Per cluster on the test set (the detector's clusters, before one-per-dock matching; "
        "the whole detector's precision, recall and centre error: "
        "benchmarks/results/frontends.md):",
        "",
        "| noise sigma m | clusters | accuracy | dock clusters' class | not docks rejected | "
        "ship sterns rejected | footprint centre error median m |",
        "|---|---|---|---|---|---|---|",
        *[
            f"| {sigma:.2f} | {r['clusters']} | {100 * r['accuracy']:.1f}% | "
            f"{100 * r['dock_class']:.1f}% | {100 * r['rejected']:.1f}% | {r['sterns']} | "
            f"{r['centre_median']:.2f} |"
            for sigma, r in metrics.items()
        ],
        "",
        "Limits: trained on simulated box-built docks and distractors; a real dock of another "
        "shape (a finger pier, a floating pontoon with boats along it) is outside what it saw.",
        "",
    ]
    path.write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("build/docks"))
    parser.add_argument("--out", type=Path, default=SHIPPED_MODEL)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    data = dict(np.load(args.data / "train.npz"))
    clusters = unpack_clusters(data)
    scenes = np.unique(data["scene"])
    calibration = np.random.default_rng(0).choice(
        scenes, int(CALIBRATION_SHARE * len(scenes)), replace=False
    )
    held_out = np.isin(data["scene"], calibration)
    fit, held = Split.of(data, clusters, ~held_out), Split.of(data, clusters, held_out)
    test = Split.load(args.data / "test.npz")
    chosen, tried = choose_classifier(fit, held)
    footprint = regressor().fit(fit.features[fit.docks], fit.footprints[fit.docks])
    covariances = residual_covariances(chosen.classes_, footprint.predict(held.features), held)
    export(chosen, footprint, fit.features.shape[1], covariances, args.out)
    check = check_export(args.out, chosen, footprint, test)
    metrics = cluster_metrics(chosen, footprint, test)
    labels, counts = np.unique(fit.labels, return_counts=True)
    sizes = {
        "fit": len(fit.labels),
        "calibration": len(held.labels),
        "test": len(test.labels),
        "labels": ", ".join(
            f"{label} {count}" for label, count in zip(labels, counts, strict=True)
        ),
    }
    model_card(args.out.with_suffix(".md"), args.data, sizes, tried, check, metrics)
    log.info("%s: %.2f MB; %s", args.out, args.out.stat().st_size / 1e6, metrics)


if __name__ == "__main__":
    main()
