"""MCAP recordings of transitions, viewable in Foxglove, lossless to and from LeRobot.

Channels (JSON encoding, JSON-schema):
  /kaoffline/transition   one message per step: every contract field + episode_index, frame_index
  /scene/goal, /scene/object, /scene/gripper   foxglove.PoseInFrame in frame "world"
Metadata record "kaoffline": the run's provenance, each value JSON-encoded.

A recording is a folder of `episodes-NNNNNN.mcap` files (one per written batch, each written under a
temporary name and renamed, so a killed run leaves only whole files) or a single .mcap file.
Floats are written as the float64 repr of the float32 value, which reads back bit-exact.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from kaoffline.data.schema import FPS, DataError

TRANSITION_TOPIC = "/kaoffline/transition"
SCENE_TOPICS = {"/scene/goal": "observation.desired_goal", "/scene/object": "next.observation.achieved_goal"}
GRIPPER_TOPIC = "/scene/gripper"
FRAME_NS = 1_000_000_000 // FPS
BATCH_RECORD = "kaoffline.batch"  # metadata: which episodes a file holds, so counting reads no messages

_POSE_SCHEMA = {
    "title": "foxglove.PoseInFrame", "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
        "frame_id": {"type": "string"},
        "pose": {"type": "object", "properties": {
            "position": {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}},
            "orientation": {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}}},
    },
}


def _transition_schema(features: dict) -> dict:
    props = {"episode_index": {"type": "integer"}, "frame_index": {"type": "integer"}}
    for k, spec in features.items():
        item = {"type": "boolean"} if spec["dtype"] == "bool" else {"type": "number"}
        props[k] = {"type": "array", "items": item, "minItems": spec["shape"][0], "maxItems": spec["shape"][0]}
    return {"title": "kaoffline.Transition", "type": "object", "properties": props, "required": list(props)}


def _pose(ns: int, xyz) -> bytes:
    return json.dumps({"timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}, "frame_id": "world",
                       "pose": {"position": dict(zip("xyz", map(float, xyz))),
                                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}).encode()


def write_mcap(path: Path, episodes: list[dict[str, np.ndarray]], first_episode: int, features: dict, meta: dict) -> None:
    """Write `episodes` (numbered from `first_episode`) to one MCAP file, atomically."""
    from mcap.writer import Writer

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="kaoffline")
        tschema = w.register_schema("kaoffline.Transition", "jsonschema", json.dumps(_transition_schema(features)).encode())
        pschema = w.register_schema("foxglove.PoseInFrame", "jsonschema", json.dumps(_POSE_SCHEMA).encode())
        tchan = w.register_channel(TRANSITION_TOPIC, "json", tschema)
        pchans = {t: w.register_channel(t, "json", pschema) for t in [*SCENE_TOPICS, GRIPPER_TOPIC]}
        keys = list(features)
        for e, ep in enumerate(episodes):
            index = first_episode + e
            columns = {k: ep[k].tolist() for k in keys}  # float32 -> python float: exact
            for t in range(len(ep[keys[0]])):
                ns = (index * len(ep[keys[0]]) + t) * FRAME_NS
                msg = {"episode_index": index, "frame_index": t, **{k: columns[k][t] for k in keys}}
                w.add_message(tchan, log_time=ns, publish_time=ns, data=json.dumps(msg).encode())
                for topic, key in SCENE_TOPICS.items():
                    w.add_message(pchans[topic], log_time=ns, publish_time=ns, data=_pose(ns, columns[key][t]))
                w.add_message(pchans[GRIPPER_TOPIC], log_time=ns, publish_time=ns,
                              data=_pose(ns, columns["next.observation.state"][t][:3]))
        w.add_metadata("kaoffline", {k: json.dumps(v) for k, v in meta.items()})
        w.add_metadata(BATCH_RECORD, {"first_episode": str(first_episode), "episodes": str(len(episodes))})
        w.finish()
    os.replace(tmp, path)


def mcap_files(src: Path) -> list[Path]:
    src = Path(src)
    if src.is_file():
        return [src]
    files = sorted(src.glob("*.mcap"))
    if not files:
        raise DataError(f"{src}: no .mcap files (expected an MCAP recording)")
    return files


def mcap_summary(src: Path) -> tuple[dict, int]:
    """(provenance, number of episodes) of a recording, from its metadata records only."""
    from mcap.reader import make_reader

    meta, n = {}, 0
    for path in mcap_files(src):
        try:
            with open(path, "rb") as f:
                records = {r.name: r.metadata for r in make_reader(f).iter_metadata()}
        except Exception as e:  # the mcap reader raises many kinds on damaged files
            raise DataError(f"{path}: not a readable MCAP file ({type(e).__name__}: {e})") from None
        if BATCH_RECORD not in records or "kaoffline" not in records:
            raise DataError(f"{path}: no {BATCH_RECORD!r} metadata record (not a kaoffline recording)")
        meta = {k: json.loads(v) for k, v in records["kaoffline"].items()}
        n += int(records[BATCH_RECORD]["episodes"])
    return meta, n


def read_mcap(src: Path) -> tuple[list[dict[str, np.ndarray]], dict, dict]:
    """Episodes, provenance and features of an MCAP recording (a file or a folder of them)."""
    from mcap.reader import make_reader

    rows: dict[int, list[dict]] = {}
    meta: dict = {}
    features: dict | None = None
    for path in mcap_files(src):
        try:
            with open(path, "rb") as f:
                reader = make_reader(f)
                for schema, _channel, message in reader.iter_messages(topics=[TRANSITION_TOPIC]):
                    if features is None:
                        features = _features_from_schema(json.loads(schema.data), path)
                    m = json.loads(message.data)
                    rows.setdefault(m["episode_index"], []).append(m)
                for record in reader.iter_metadata():
                    if record.name == "kaoffline":
                        meta = {k: json.loads(v) for k, v in record.metadata.items()}
        except DataError:
            raise
        except Exception as e:  # the mcap reader raises many kinds on damaged files
            raise DataError(f"{path}: not a readable MCAP file ({type(e).__name__}: {e})") from None
    if features is None:
        raise DataError(f"{src}: no {TRANSITION_TOPIC} messages (not a kaoffline recording)")
    episodes = []
    for index in sorted(rows):
        msgs = sorted(rows[index], key=lambda m: m["frame_index"])
        ep = {}
        for k, spec in features.items():
            try:
                ep[k] = np.array([m[k] for m in msgs], dtype=spec["dtype"]).reshape(len(msgs), *spec["shape"])
            except (KeyError, ValueError) as e:
                raise DataError(f"{src}: episode {index} field {k!r} unreadable ({e})") from None
        episodes.append(ep)
    if sorted(rows) != list(range(len(rows))):
        raise DataError(f"{src}: episode indices are not 0..{len(rows) - 1} (a recording file is missing)")
    return episodes, meta, features


def _features_from_schema(schema: dict, path: Path) -> dict:
    from kaoffline.data.schema import collect_features

    props = schema.get("properties", {})
    if "observation.state" not in props:
        raise DataError(f"{path}: transition schema has no 'observation.state' field")
    features = collect_features(props["observation.state"]["maxItems"])
    extra = [k for k in props if k not in features and k not in ("episode_index", "frame_index")]
    for k in extra:  # annotation columns and other float/bool arrays carried along
        kind = "bool" if props[k]["items"]["type"] == "boolean" else "float32"
        features[k] = {"dtype": kind, "shape": (props[k]["maxItems"],), "names": None}
    return features
