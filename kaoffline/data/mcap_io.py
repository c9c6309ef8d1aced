"""MCAP recordings of transitions, viewable in Foxglove, lossless to and from LeRobot.

Channels:
  /kaoffline/transition   JSON (JSON-schema), one message per step: every contract field + episode_index,
                          frame_index; the only channel read back
  /scene                  foxglove.SceneUpdate: table, object (box, or puck for FetchSlide), goal sphere
                          (radius = the success threshold) and gripper, for Foxglove's 3D panel
  /scene/goal, /scene/object, /scene/gripper   foxglove.PoseInFrame
The Foxglove channels carry Foxglove's official protobuf schemas and encodings, from foxglove-sdk; all
are in frame "world" (MuJoCo's world frame) and show s_t, the state the step's action was taken in.
Metadata record "kaoffline": the run's provenance, each value JSON-encoded.

A recording is a folder of `episodes-NNNNNN.mcap` files (one per written batch, each written under a
temporary name and renamed, so a killed run leaves only whole files) or a single .mcap file.
Floats are written as the float64 repr of the float32 value, which reads back bit-exact.
"""

from __future__ import annotations

import functools
import json
import math
import os
from pathlib import Path

import numpy as np

from kaoffline.data.schema import FPS, DataError
from kaoffline.data.validate import check_values, one_line, value_rule

TRANSITION_TOPIC = "/kaoffline/transition"
SCENE_TOPIC = "/scene"
SCENE_TOPICS = {"/scene/goal": "observation.desired_goal", "/scene/object": "observation.achieved_goal"}
GRIPPER_TOPIC = "/scene/gripper"
FRAME = "world"
FRAME_NS = 1_000_000_000 // FPS
BATCH_RECORD = "kaoffline.batch"  # metadata: which episodes a file holds, so counting reads no messages

# The scene's geometry is read from the env's own MuJoCo XML in gymnasium-robotics (assets/fetch/).
_FETCH_XML = {
    "FetchReach": "reach.xml",
    "FetchPush": "push.xml",
    "FetchPickAndPlace": "pick_and_place.xml",
    "FetchSlide": "slide.xml",
}
DEFAULT_DISTANCE_THRESHOLD = 0.05  # every Fetch env's success radius (gymnasium-robotics fetch_env.py)
# Fingers, measured on the MuJoCo model (robot.xml has them only as body/geom offsets in the gripper's
# frame): each finger box's centre sits at the grip site + (0, +-(_FINGER_Y + its joint position), _FINGER_Z),
# world-axis-aligned with these full extents (the mocap weld holds the gripper pointing down); the right
# finger, first of the observation's pair of finger joints, is on +y.
_FINGER_Y, _FINGER_Z, _FINGER_SIZE = 0.0079, 0.02, (0.027, 0.014, 0.077)
_COLORS = {
    "table": (0.55, 0.45, 0.35, 1.0),
    "object": (0.15, 0.35, 0.85, 1.0),
    "goal": (0.9, 0.1, 0.1, 0.35),
    "gripper": (0.3, 0.3, 0.3, 1.0),
}


def _transition_schema(features: dict) -> dict:
    props = {"episode_index": {"type": "integer"}, "frame_index": {"type": "integer"}}
    for k, spec in features.items():
        item = {"type": "boolean"} if spec["dtype"] == "bool" else {"type": "number"}
        props[k] = {"type": "array", "items": item, "minItems": spec["shape"][0], "maxItems": spec["shape"][0]}
    return {"title": "kaoffline.Transition", "type": "object", "properties": props, "required": list(props)}


def _task(meta: dict, features: dict) -> str:
    """ "FetchPush" etc. from the provenance's env id; without one, Reach is told by its 10-long observation."""
    task = str(meta.get("env_id", "")).split("-")[0]
    if task in _FETCH_XML:
        return task
    return "FetchReach" if features["observation.state"]["shape"][0] == 10 else ""


@functools.lru_cache(maxsize=None)
def _fetch_geometry(task: str) -> dict:
    """{"table": (centre, full size), "object": (geom type, full size)} from the env's XML (entries absent
    where the env has none or its XML is not found: the scene then goes without them)."""
    import importlib.util
    import xml.etree.ElementTree as ET

    spec = importlib.util.find_spec("gymnasium_robotics")  # locates the package without importing it
    if task not in _FETCH_XML or spec is None or not spec.submodule_search_locations:
        return {}
    xml = Path(list(spec.submodule_search_locations)[0]) / "envs/assets/fetch" / _FETCH_XML[task]
    if not xml.is_file():
        return {}
    root, out = ET.parse(xml).getroot(), {}
    floats = lambda text: [float(v) for v in text.split()]  # noqa: E731
    table = root.find(".//body[@name='table0']")
    if table is not None and table.find("geom") is not None:
        out["table"] = (floats(table.get("pos")), [2 * v for v in floats(table.find("geom").get("size"))])
    obj = root.find(".//geom[@name='object0']")
    if obj is not None:
        kind, size = obj.get("type", "sphere"), floats(obj.get("size"))
        # MuJoCo sizes are half-extents; a cylinder's are (radius, half-height)
        out["object"] = (kind, [2 * size[0], 2 * size[0], 2 * size[1]] if kind == "cylinder" else [2 * v for v in size])
    return out


def _euler_to_quat(euler) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the Fetch observation's object rotation: the inverse of gymnasium-robotics'
    rotations.mat2euler (its euler2quat, written out here so that writing never imports the env package)."""
    ai, aj, ak = euler[2] / 2, -euler[1] / 2, euler[0] / 2
    si, sj, sk = math.sin(ai), math.sin(aj), math.sin(ak)
    ci, cj, ck = math.cos(ai), math.cos(aj), math.cos(ak)
    cc, cs, sc, ss = ci * ck, ci * sk, si * ck, si * sk
    return (cj * cs - sj * sc, -(cj * ss + sj * cc), cj * sc - sj * cs, cj * cc + sj * ss)


class _Scene:
    """Foxglove messages of one recording's steps, built with foxglove-sdk's message classes."""

    def __init__(self, meta: dict, features: dict, where: Path):
        from foxglove import messages as fm

        self.fm = fm
        self.task = _task(meta, features)
        self.geometry = _fetch_geometry(self.task)
        self.has_object = self.task != "FetchReach" and features["observation.state"]["shape"][0] >= 14
        threshold = meta.get("distance_threshold", DEFAULT_DISTANCE_THRESHOLD)
        if not isinstance(threshold, (int, float)) or isinstance(threshold, bool) or not threshold > 0:
            raise DataError(
                f"{where}: provenance field 'distance_threshold' (the goal sphere's radius): "
                f"expected a positive number, got {threshold!r}"
            )
        self.goal_size = 2 * float(threshold)
        self.colors = {k: fm.Color(r=r, g=g, b=b, a=a) for k, (r, g, b, a) in _COLORS.items()}

    def _pose(self, xyz, quat=(0.0, 0.0, 0.0, 1.0)):
        fm = self.fm
        x, y, z = map(float, xyz)
        qx, qy, qz, qw = quat
        return fm.Pose(position=fm.Vector3(x=x, y=y, z=z), orientation=fm.Quaternion(x=qx, y=qy, z=qz, w=qw))

    def _vec(self, size):
        return self.fm.Vector3(x=float(size[0]), y=float(size[1]), z=float(size[2]))

    def timestamp(self, ns: int):
        return self.fm.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)

    def pose_in_frame(self, ns: int, xyz) -> bytes:
        return self.fm.PoseInFrame(timestamp=self.timestamp(ns), frame_id=FRAME, pose=self._pose(xyz)).encode()

    def update(self, ns: int, state, goal) -> bytes:
        """The scene at one step: `state` the observation vector, `goal` the desired goal."""
        fm, ts, c = self.fm, self.timestamp(ns), self.colors
        entity = lambda id, **kw: fm.SceneEntity(timestamp=ts, frame_id=FRAME, id=id, **kw)  # noqa: E731
        entities = []
        if "table" in self.geometry:
            centre, size = self.geometry["table"]
            entities.append(
                entity(
                    "table", cubes=[fm.CubePrimitive(pose=self._pose(centre), size=self._vec(size), color=c["table"])]
                )
            )
        if self.has_object:
            kind, size = self.geometry.get("object", ("box", (0.05, 0.05, 0.05)))
            prim = dict(
                pose=self._pose(state[3:6], _euler_to_quat(state[11:14])), size=self._vec(size), color=c["object"]
            )
            shape = (
                {"cylinders": [fm.CylinderPrimitive(**prim, bottom_scale=1.0, top_scale=1.0)]}
                if kind == "cylinder"
                else {"cubes": [fm.CubePrimitive(**prim)]}
            )
            entities.append(entity("object", **shape))
        entities.append(
            entity(
                "goal",
                spheres=[
                    fm.SpherePrimitive(pose=self._pose(goal), size=self._vec([self.goal_size] * 3), color=c["goal"])
                ],
            )
        )
        if len(state) >= 3:  # every Fetch observation starts with the grip site's position
            grip = [float(v) for v in state[:3]]
            fingers = state[9:11] if self.has_object else state[3:5]
            cubes = [
                fm.CubePrimitive(
                    pose=self._pose([grip[0], grip[1] + side * (_FINGER_Y + float(q)), grip[2] + _FINGER_Z]),
                    size=self._vec(_FINGER_SIZE),
                    color=c["gripper"],
                )
                for side, q in zip((1, -1), fingers)
            ]
            entities.append(
                entity(
                    "gripper",
                    cubes=cubes,
                    spheres=[
                        fm.SpherePrimitive(pose=self._pose(grip), size=self._vec([0.015] * 3), color=c["gripper"])
                    ],
                )
            )
        return fm.SceneUpdate(entities=entities).encode()


def write_mcap(
    path: Path, episodes: list[dict[str, np.ndarray]], first_episode: int, features: dict, meta: dict
) -> None:
    """Write `episodes` (numbered from `first_episode`) to one MCAP file, atomically."""
    from mcap.writer import Writer

    path = Path(path)
    scene = _Scene(meta, features, path)  # checks the provenance it draws on before anything is written
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="kaoffline")
        tschema = w.register_schema(
            "kaoffline.Transition", "jsonschema", json.dumps(_transition_schema(features)).encode()
        )
        official = {name: getattr(scene.fm, name).get_schema() for name in ("SceneUpdate", "PoseInFrame")}
        fschema = {name: w.register_schema(s.name, s.encoding, s.data) for name, s in official.items()}
        tchan = w.register_channel(TRANSITION_TOPIC, "json", tschema)
        schan = w.register_channel(SCENE_TOPIC, "protobuf", fschema["SceneUpdate"])
        pchans = {t: w.register_channel(t, "protobuf", fschema["PoseInFrame"]) for t in [*SCENE_TOPICS, GRIPPER_TOPIC]}
        keys = list(features)
        for e, ep in enumerate(episodes):
            index = first_episode + e
            columns = {k: ep[k].tolist() for k in keys}  # float32 -> python float: exact
            for t in range(len(ep[keys[0]])):
                ns = (index * len(ep[keys[0]]) + t) * FRAME_NS
                msg = {"episode_index": index, "frame_index": t, **{k: columns[k][t] for k in keys}}
                w.add_message(tchan, log_time=ns, publish_time=ns, data=json.dumps(msg).encode())
                state = columns["observation.state"][t]
                w.add_message(
                    schan,
                    log_time=ns,
                    publish_time=ns,
                    data=scene.update(ns, state, columns["observation.desired_goal"][t]),
                )
                for topic, key in SCENE_TOPICS.items():
                    w.add_message(
                        pchans[topic], log_time=ns, publish_time=ns, data=scene.pose_in_frame(ns, columns[key][t])
                    )
                if len(state) >= 3:
                    w.add_message(
                        pchans[GRIPPER_TOPIC], log_time=ns, publish_time=ns, data=scene.pose_in_frame(ns, state[:3])
                    )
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


def _metadata(path: Path, record: dict, name: str) -> dict:
    """A metadata record's values, each JSON-encoded (as `write_mcap` writes them)."""
    try:
        return {k: json.loads(v) for k, v in record.items()}
    except json.JSONDecodeError as e:
        raise DataError(f"{path}: metadata record {name!r} holds a value that is not valid JSON ({e.msg})") from None


def mcap_summary(src: Path) -> tuple[dict, int]:
    """(provenance, number of episodes) of a recording, from its metadata records only."""
    from mcap.reader import make_reader

    meta, n = {}, 0
    for path in mcap_files(src):
        try:
            with open(path, "rb") as f:
                records = {r.name: r.metadata for r in make_reader(f).iter_metadata()}
        except Exception as e:  # the mcap reader raises many kinds on damaged files
            raise DataError(f"{path}: not a readable MCAP file ({type(e).__name__}: {one_line(e)})") from None
        if BATCH_RECORD not in records or "kaoffline" not in records:
            raise DataError(f"{path}: no {BATCH_RECORD!r} metadata record (not a kaoffline recording)")
        meta = _metadata(path, records["kaoffline"], "kaoffline")
        count = records[BATCH_RECORD].get("episodes", "")
        if not count.isdigit():
            raise DataError(f"{path}: metadata record {BATCH_RECORD!r} field 'episodes' is {count!r}, expected a count")
        n += int(count)
    return meta, n


def read_mcap(src: Path) -> tuple[list[dict[str, np.ndarray]], dict, dict]:  # noqa: C901 (one pass over the messages, a branch per topic and per check)
    """Episodes, provenance and features of an MCAP recording (a file or a folder of them),
    checked: the chunks' CRCs, every message holds every field of the schema, each episode's
    frames are 0..T-1 once and in one file, and the values are in the data contract's ranges."""
    from mcap.reader import make_reader

    rows: dict[int, list[dict]] = {}
    origin: dict[int, Path] = {}
    meta: dict = {}
    features: dict | None = None
    for path in mcap_files(src):
        try:
            with open(path, "rb") as f:
                reader = make_reader(f, validate_crcs=True)  # a flipped byte in a chunk: refused, not another value
                for schema, _channel, message in reader.iter_messages(topics=[TRANSITION_TOPIC]):
                    if features is None:
                        features = _features_from_schema(json.loads(schema.data), path)
                    m = json.loads(message.data)
                    index = m["episode_index"] if isinstance(m, dict) else None
                    if not isinstance(index, int) or isinstance(index, bool) or index < 0:
                        raise DataError(
                            f"{path}: a {TRANSITION_TOPIC} message's field 'episode_index' is "
                            f"{one_line(json.dumps(index), 40)}, expected an episode number"
                        )
                    if origin.setdefault(index, path) != path:
                        raise DataError(
                            f"{path}: holds frames of episode {index}, which {origin[index].name} holds too"
                        )
                    rows.setdefault(index, []).append(m)
                for record in reader.iter_metadata():
                    if record.name == "kaoffline":
                        meta = _metadata(path, record.metadata, "kaoffline")
        except DataError:
            raise
        except Exception as e:  # the mcap reader raises many kinds on damaged files
            raise DataError(f"{path}: not a readable MCAP file ({type(e).__name__}: {one_line(e)})") from None
    if features is None:
        raise DataError(f"{src}: no {TRANSITION_TOPIC} messages (not a kaoffline recording)")
    episodes = []
    for index in sorted(rows):
        path = origin[index]
        try:
            msgs = sorted(rows[index], key=lambda m: m["frame_index"])
            frames = [m["frame_index"] for m in msgs]
        except (KeyError, TypeError):
            raise DataError(f"{path}: episode {index}: a message without an integer field 'frame_index'") from None
        if frames != list(range(len(msgs))):
            missing = sorted(set(range(len(msgs))) - set(frames))
            raise DataError(
                f"{path}: episode {index} has frame_index {missing[0] if missing else frames[-1]} "
                f"{'missing' if missing else 'out of place'}; expected each of 0..{len(msgs) - 1} once"
            )
        ep = {}
        for k, spec in features.items():
            try:
                ep[k] = np.array([m[k] for m in msgs], dtype=spec["dtype"]).reshape(len(msgs), *spec["shape"])
            except (KeyError, ValueError, TypeError) as e:
                raise DataError(
                    f"{path}: episode {index} field {k!r} unreadable ({type(e).__name__}: {one_line(e, 80)}); "
                    f"expected {spec['dtype']} lists of {spec['shape'][0]}"
                ) from None
        episodes.append(ep)
    if sorted(rows) != list(range(len(rows))):
        raise DataError(f"{src}: episode indices are not 0..{len(rows) - 1} (a recording file is missing)")
    _check_episode_values(episodes, origin)
    return episodes, meta, features


def _check_episode_values(episodes: list[dict[str, np.ndarray]], origin: dict[int, Path]) -> None:
    """The data contract's value ranges over all episodes at once (vectorised)."""
    if not episodes:
        return
    lengths = np.array([len(next(iter(e.values()))) for e in episodes])
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    stacked = {k: np.concatenate([e[k] for e in episodes]) for k in episodes[0] if value_rule(k)}

    def locate(row: int) -> tuple[Path, str]:
        e = int(np.searchsorted(starts, row, side="right") - 1)
        return origin[e], f"episode {e}, frame {row - starts[e]}"

    check_values(stacked, None, locate)


def _features_from_schema(schema: dict, path: Path) -> dict:
    from kaoffline.data.schema import SIM_STATE_KEY, collect_features

    props = schema.get("properties") if isinstance(schema, dict) else None
    if not isinstance(props, dict) or "observation.state" not in props:
        raise DataError(f"{path}: transition schema has no 'observation.state' field")
    for k, prop in props.items():
        if k in ("episode_index", "frame_index"):
            continue
        size = prop.get("maxItems") if isinstance(prop, dict) else None
        kind = (
            prop.get("items", {}).get("type")
            if isinstance(prop, dict) and isinstance(prop.get("items"), dict)
            else None
        )
        if not isinstance(size, int) or isinstance(size, bool) or size < 1 or kind not in ("number", "boolean"):
            raise DataError(
                f"{path}: transition schema field {k!r} is {one_line(json.dumps(prop), 80)}, expected an "
                f"array of numbers or booleans with maxItems >= 1"
            )
    features = collect_features(props["observation.state"]["maxItems"])
    for k in features:
        if k not in props:
            raise DataError(f"{path}: transition schema has no {k!r} field (expected the kaoffline data contract)")
        if props[k]["maxItems"] != features[k]["shape"][0]:
            raise DataError(
                f"{path}: transition schema field {k!r} has maxItems {props[k]['maxItems']}, expected "
                f"{features[k]['shape'][0]}"
            )
    extra = [k for k in props if k not in features and k not in ("episode_index", "frame_index")]
    for k in extra:  # annotation columns and other float/bool arrays carried along
        # the simulator state is float64 (replay restores it bit for bit); the rest float32
        kind = "bool" if props[k]["items"]["type"] == "boolean" else "float64" if k == SIM_STATE_KEY else "float32"
        features[k] = {"dtype": kind, "shape": (props[k]["maxItems"],), "names": None}
    return features
