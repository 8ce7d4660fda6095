"""What the daemon serves and replay writes: pose, map and status as JSON-ready dicts."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from slam.estimator import Estimator
from slam.live import LiveMap
from slam.mapview import MapView
from slam.placement import LiveDetection, PoseEstimate
from slam.reorder import known
from slam.sensors.ais import PlacedTarget, identity
from transport.wire.schema import PoseMsg


def pose_message(estimator: MapView, estimate: PoseEstimate) -> PoseMsg:
    q = estimate.pose.rotation().toQuaternion()
    message = {
        "stamp": estimate.stamp,
        "position": estimate.position.tolist(),
        "quaternion_xyzw": [q.x(), q.y(), q.z(), q.w()],
        "velocity": np.asarray(estimate.velocity).tolist(),
        "covariance": estimate.covariance.tolist(),
        "keyframe": estimate.keyframe,
        "keyframe_stamp": estimator.keyframe_time(estimate.keyframe),
        "propagated": estimate.stamp > estimator.keyframe_time(estimate.keyframe),
        **georeference(estimator, estimate.position),
    }
    return PoseMsg.model_validate(message)


def map_snapshot(
    estimator: MapView,
    include_trajectory: bool = False,
    include_graph: bool = False,
    cache: EntryCache | None = None,
) -> dict:
    """The map (`asv.map/1`): datum, latest pose, landmarks and tracks, and on request every
    keyframe's estimate."""
    latest = estimator.latest()
    frame = estimator.local_frame
    snapshot = {
        "schema": "asv.map/1",
        "frame_id": "map",
        "datum": None if frame is None else vars(frame.datum),
        "keyframes": estimator.num_keyframes,
        "pose": None
        if latest is None
        else pose_message(estimator, latest).model_dump(
            mode="json", by_alias=True, exclude_none=True
        ),
    }
    snapshot["landmarks"] = identified(estimator, landmark_entries(estimator, cache=cache))
    snapshot["ais_targets"] = ais_entries(estimator)
    snapshot["live_detections"] = live_entries(estimator)
    if include_graph:
        snapshot["graph"] = graph(estimator)
    if include_trajectory:
        trajectory = estimator.trajectory()
        snapshot["trajectory"] = [
            [stamp, *pose.translation().tolist(), *_xyzw(pose)] for stamp, pose in trajectory
        ]
        snapshot.update(estimator.map_layers(trajectory))
    return snapshot


def _xyzw(pose) -> list[float]:
    q = pose.rotation().toQuaternion()
    return [q.x(), q.y(), q.z(), q.w()]


def georeference(view: MapView, position: np.ndarray) -> dict:
    """`wgs84` and `utm` of a map position, when the map is tied to WGS84."""
    frame = view.local_frame
    if frame is None or not view.georeferenced:
        return {}
    lat, lon, h = frame.to_wgs84(position)
    return {
        "wgs84": {"latitude_deg": lat, "longitude_deg": lon, "altitude_m": h},
        "utm": frame.to_utm(position),
    }


def ellipse(covariance: np.ndarray, sigmas: float = 3.0) -> dict:
    """Horizontal covariance ellipse: semi-axes (m) at `sigmas` and the major axis's ENU angle."""
    values, vectors = np.linalg.eigh(np.asarray(covariance)[:2, :2])
    major = vectors[:, 1]
    return {
        "sigmas": sigmas,
        "semi_major": float(sigmas * np.sqrt(max(values[1], 0.0))),
        "semi_minor": float(sigmas * np.sqrt(max(values[0], 0.0))),
        "angle_rad": float(np.arctan2(major[1], major[0])),
    }


class EntryCache:
    """Each static landmark's entry, made again only when the landmark changed: georeferencing
    and the ellipse cost about 0.2 ms an object, so a map of a thousand would cost every query
    and every change message 0.2 s; with this, what changed."""

    def __init__(self) -> None:
        self._entries: dict[int, tuple[tuple, dict]] = {}

    def get(self, key: tuple) -> dict | None:
        kept = self._entries.get(key[0])
        return kept[1] if kept is not None and kept[0] == key else None

    def put(self, key: tuple, entry: dict) -> dict:
        self._entries[key[0]] = (key, entry)
        return entry

    def keep(self, ids: set[int]) -> None:
        """Forget the landmarks no longer in the map."""
        for lid in [lid for lid in self._entries if lid not in ids]:
            del self._entries[lid]

    def forget(self, ids: set[int]) -> None:
        """Forget these landmarks (gone from the map, or no longer static)."""
        for lid in ids:
            self._entries.pop(lid, None)


class PublishedLandmarks:
    """The landmarks as the change messages have told them (`entries`): a landmark is told
    again when its state or class changed, or it moved or changed speed by more than 1 cm
    (per s), against what was told."""

    def __init__(self, cache: EntryCache) -> None:
        self.entries: dict[int, dict] = {}
        self._cache = cache

    def changes(self, view: LiveMap, ids: set[int] | None) -> tuple[list[dict], list[int]]:
        """The entries to tell and the ids removed, of the landmarks among `ids` (changed since
        the last call; None: every landmark may have) and the tracks (predicted to the newest
        capture time). Comparing only those: on a map of 600 buoys every entry cost 27 ms."""
        if ids is not None:
            ids = ids | view.tracks
        current = {
            entry["id"]: entry for entry in landmark_entries(view, cache=self._cache, ids=ids)
        }
        told = self.entries
        changed = [entry for lid, entry in current.items() if _changed(told.get(lid), entry)]
        compared = told.keys() if ids is None else ids & told.keys()
        removed = sorted(lid for lid in compared if lid not in current)
        told.update((entry["id"], entry) for entry in changed)
        for lid in removed:
            del told[lid]
        return changed, removed


def _changed(before: dict | None, after: dict) -> bool:
    if before is None or (before["state"], before["class"]) != (after["state"], after["class"]):
        return True
    moved = np.linalg.norm(np.subtract(after["position"], before["position"]))
    sped = np.linalg.norm(np.subtract(after["velocity"], before["velocity"]))
    return bool(moved > 0.01 or sped > 0.01)


def landmark_entries(
    estimator: MapView,
    stamp: float | None = None,
    cache: EntryCache | None = None,
    ids: set[int] | None = None,
) -> list[dict]:
    """Static landmarks and moving tracks of the live map (tracks predicted to `stamp`), or
    those of them among `ids`; with a `cache`, a static landmark's entry is reused while it is
    unchanged."""
    stamp = estimator.newest_stamp if stamp is None else stamp
    cache = EntryCache() if cache is None else cache  # without one, every entry made afresh
    mapped = estimator.mapped_landmarks()
    book = estimator.landmarks.landmarks
    chosen = book.values() if ids is None else (book[i] for i in sorted(ids) if i in book)
    entries = []
    for landmark in chosen:
        if landmark.state == "tentative":
            continue
        if landmark.state != "static":
            entries.append(_track_entry(estimator, landmark, stamp))
            continue
        position, covariance = mapped[landmark.id]
        key = (
            landmark.id,
            landmark.object_class,
            landmark.observations,
            landmark.last_seen,
            position.tobytes(),
            covariance.tobytes(),
            None if landmark.extent is None else landmark.extent.tobytes(),
            estimator.georeferenced,
        )
        entry = cache.get(key)
        if entry is None:
            entry = cache.put(key, _static_entry(estimator, landmark, position, covariance))
        entries.append(entry)
    present = {entry["id"] for entry in entries}
    if ids is None:
        cache.keep(present)
    else:
        cache.forget(ids - present)
    return entries


def identified(view: MapView, entries: list[dict]) -> list[dict]:
    """Landmark entries with the sources that saw each (detectors, and `ais` when an AIS station
    was matched to it) and who it is by AIS: a vessel's station (or `ais: "none"`), the aid to
    navigation a mark is."""
    of_landmark, targets = view.identities.of_landmark, view.ais_targets.targets
    landmarks = view.landmarks.landmarks
    result = []
    for entry in entries:
        mmsi = of_landmark.get(entry["id"])
        sources = sorted(landmarks[entry["id"]].sources) + (["ais"] if mmsi else [])
        extra: dict = {"sources": sources}
        if mmsi in targets:  # a vessel's station, or the aid to navigation a mark is
            extra["ais"] = identity(targets[mmsi])
        elif entry["class"].startswith("vessel"):
            extra["ais"] = "none"
        result.append({**entry, **extra})
    return result


def ais_entries(view: MapView, stamp: float | None = None) -> list[dict]:
    """Every AIS station in the map frame at `stamp` (default: the newest capture time), with
    the mapped vessel it was matched to (`landmark`, else null) and whether the sensors
    contradict its reported position (`position_suspect`)."""
    frame = view.local_frame
    if frame is None or not view.ais_targets.targets:
        return []
    stamp = view.newest_stamp if stamp is None else stamp
    of_station = view.identities.of_station
    landmarks = view.landmarks.landmarks
    entries = []
    for placed in view.ais_targets.placed(frame, stamp):
        landmark = of_station.get(placed.mmsi)
        seen_by = sorted(landmarks[landmark].sources) if landmark in landmarks else []
        entries.append(_ais_entry(view, placed, landmark, ["ais", *seen_by]))
    return entries


def _ais_entry(view: MapView, placed: PlacedTarget, landmark: int | None, sources) -> dict:
    report = placed.target.position
    entry = {
        "id": None,
        "mmsi": placed.mmsi,
        "class": identity(placed.target)["class"],
        "state": "static" if placed.target.is_aid else "moving",
        "landmark": landmark,
        "sources": sources,
        "position_suspect": placed.mmsi in view.identities.suspect,
        "report_stamp": report.stamp,
        "age_s": placed.age,
        "speed_mps": report.speed_mps,
        "course_deg": report.course_deg,
        "heading_deg": report.heading_deg,
        "antenna_position": placed.antenna.tolist(),
        "velocity_covariance": placed.velocity_covariance.tolist(),
        "ais": identity(placed.target),
    }
    return _placed(view, entry, placed.position, placed.covariance, placed.velocity)


def obstacle_entries(view: MapView, cache: EntryCache | None = None) -> list[dict]:
    """What the obstacles query selects from: the mapped landmarks and tracks, and the AIS
    stations no sensor has seen (`sources: ["ais"]`)."""
    ais_only = [entry for entry in ais_entries(view) if entry["landmark"] is None]
    return identified(view, landmark_entries(view, cache=cache)) + ais_only


def _common_entry(landmark) -> dict:
    return {
        "id": landmark.id,
        "class": landmark.object_class,
        "state": landmark.state,
        "observations": landmark.observations,
        "first_seen": landmark.first_seen,
        "last_seen": landmark.last_seen,
        "extent": None if landmark.extent is None else landmark.extent.tolist(),
    }


def _static_entry(estimator: MapView, landmark, position, covariance) -> dict:
    return _placed(estimator, _common_entry(landmark), position, covariance, np.zeros(3))


def _track_entry(estimator: MapView, landmark, stamp: float) -> dict:
    state, full = estimator.landmarks.track_at(landmark, stamp)
    entry = _common_entry(landmark)
    entry["velocity_covariance"] = full[3:, 3:].tolist()
    entry["predicted_to"] = stamp
    return _placed(estimator, entry, state[:3], full[:3, :3], state[3:])


def _placed(estimator: MapView, entry: dict, position, covariance, velocity) -> dict:
    entry.update(
        position=position.tolist(),
        covariance=covariance.tolist(),
        velocity=velocity.tolist(),
        ellipse=ellipse(covariance),
        **georeference(estimator, position),
    )
    return entry


def live_entries(estimator: MapView, detections: list[LiveDetection] | None = None) -> list[dict]:
    """Detections the graph has not taken in yet (the reorder lag), placed with the propagated
    pose: each matched to the landmark it would associate to, or `landmark: null` if new.
    `detections`: a subset of `estimator.live_detections()` (default: all of them)."""
    detections = estimator.live_detections() if detections is None else detections
    return [
        {
            "detector": live.detector,
            "stamp": live.stamp,
            "index": live.index,
            "class": live.object_class,
            "landmark": live.landmark,
            "ambiguous": live.ambiguous,
            "position": live.position.tolist(),
            "covariance": live.covariance.tolist(),
            "ellipse": ellipse(live.covariance),
            **georeference(estimator, live.position),
        }
        for live in detections
    ]


class EntryIndex:
    """Map entries with a KD-tree on their horizontal positions: a `radius` selection costs in
    proportion to what it returns (and log of the map), not to the map. Built once per map
    version by the daemon, for any number of queries."""

    def __init__(self, entries: list[dict]) -> None:
        self.entries = entries
        self._tree = None
        if entries:
            self._tree = cKDTree(np.array([entry["position"][:2] for entry in entries]))

    def select(self, parameters: dict, vessel_position) -> list[dict]:
        """The entries within `radius` m of the vessel (horizontally) and of the classes in
        `class` (comma-separated; `dock` takes dock_t, dock_u, ...), in map order."""
        chosen: list[int] | range = range(len(self.entries))
        if "radius" in parameters and vessel_position is not None and self._tree is not None:
            radius = float(parameters["radius"])
            chosen = sorted(self._tree.query_ball_point(vessel_position[:2], radius))
        selected = [self.entries[i] for i in chosen]
        if "class" in parameters:
            wanted = set(parameters["class"].split(","))
            selected = [
                e for e in selected if e["class"] in wanted or e["class"].split("_")[0] in wanted
            ]
        return selected


def obstacles(
    estimator: MapView,
    parameters: dict,
    cache: EntryCache | None = None,
    index: EntryIndex | None = None,
) -> dict:
    """`asv.obstacles/1`: what an obstacle-avoidance method (AVOA) needs, filtered by the selector
    parameters `radius` (m from the vessel) and `class` (comma-separated). `index`: the map's
    landmark entries, indexed already (else made now)."""
    pose = estimator.predict(estimator.newest_stamp)
    position = None if pose is None else pose.position
    index = index or EntryIndex(obstacle_entries(estimator, cache=cache))
    return {
        "schema": "asv.obstacles/1",
        "stamp": known(estimator.newest_stamp),  # null before the first input
        "frame_id": "map",
        "vessel_position": None if pose is None else pose.position.tolist(),
        "obstacles": index.select(parameters, position),
        "live_detections": EntryIndex(live_entries(estimator)).select(parameters, position),
    }


def graph(estimator: Estimator) -> dict:
    """`asv.graph/1`: the topological map, nodes and edges (thesis 3.3)."""
    trajectory = estimator.trajectory()
    nodes = [
        {
            "id": f"x{k}",
            "type": "odometry",
            "stamp": stamp,
            "position": pose.translation().tolist(),
            "quaternion_xyzw": _xyzw(pose),
        }
        for k, (stamp, pose) in enumerate(trajectory)
    ]
    edges = [
        {"from": f"x{k}", "to": f"x{k + 1}", "type": "odometry-odometry"}
        for k in range(len(trajectory) - 1)
    ]
    for entry in landmark_entries(estimator):
        landmark = estimator.landmarks.landmarks[entry["id"]]
        node_type = "static_landmark" if entry["state"] == "static" else "moving_landmark"
        nodes.append(
            {
                "id": f"l{entry['id']}",
                "type": node_type,
                "class": entry["class"],
                "position": entry["position"],
                "covariance": entry["covariance"],
                "ellipse": entry["ellipse"],
            }
        )
        edge_type = "odometry-static" if entry["state"] == "static" else "odometry-moving"
        for keyframe in sorted(set(landmark.keyframes)):
            edges.append({"from": f"x{keyframe}", "to": f"l{entry['id']}", "type": edge_type})
    return {"schema": "asv.graph/1", "frame_id": "map", "nodes": nodes, "edges": edges}
