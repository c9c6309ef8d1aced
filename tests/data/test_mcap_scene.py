"""The MCAP recording's Foxglove channels: Foxglove's official schemas (foxglove-sdk), and a 3D scene
(`foxglove.SceneUpdate` on /scene) whose entities sit where the dataset and the MuJoCo model say."""

from pathlib import Path

import numpy as np
import pytest

from kaoffline.collect import CollectConfig, collect
from kaoffline.collect.rollout import episode_seeds
from kaoffline.data import read_frames

SEED = 5


def _collect(root: Path, env_id: str, episodes: int, policy: str) -> Path:
    out = root / env_id
    collect(
        CollectConfig(
            env_id=env_id,
            out=str(out),
            episodes=episodes,
            policy=policy,
            seed=SEED,
            noise_std=0.1,
            flush_every=1,
            format="both",
        ),
        progress=False,
    )
    return out


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("scene")
    return {
        "FetchSlide-v4": _collect(root, "FetchSlide-v4", 2, "scripted"),
        "FetchPush-v4": _collect(root, "FetchPush-v4", 1, "scripted"),
        "FetchPickAndPlace-v4": _collect(root, "FetchPickAndPlace-v4", 1, "random"),
        "FetchReach-v4": _collect(root, "FetchReach-v4", 1, "random"),
    }


def _decoder(schema):
    """A protobuf class for `schema`, built from the FileDescriptorSet the file itself carries."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for file in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def _messages(recording: Path, topic: str) -> list[tuple[int, object]]:
    """(log_time, decoded message) of every message on `topic`, all files of the recording, in time order."""
    from mcap.reader import make_reader

    out = []
    for path in sorted((recording / "mcap").glob("*.mcap")):
        with open(path, "rb") as f:
            for schema, channel, message in make_reader(f).iter_messages(topics=[topic]):
                assert channel.message_encoding == schema.encoding == "protobuf"
                out.append((message.log_time, _decoder(schema).FromString(message.data)))
    return sorted(out, key=lambda m: m[0])


def _xyz(v) -> list[float]:
    return [v.x, v.y, v.z]


def _entities(update) -> dict:
    return {e.id: e for e in update.entities}


def test_foxglove_channels_carry_the_official_schemas(recordings):
    from foxglove import messages as fm
    from mcap.reader import make_reader

    path = sorted((recordings["FetchSlide-v4"] / "mcap").glob("*.mcap"))[0]
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    by_topic = {c.topic: (c, summary.schemas[c.schema_id]) for c in summary.channels.values()}
    for topic, official in {
        "/scene": fm.SceneUpdate.get_schema(),
        "/scene/goal": fm.PoseInFrame.get_schema(),
        "/scene/object": fm.PoseInFrame.get_schema(),
        "/scene/gripper": fm.PoseInFrame.get_schema(),
    }.items():
        channel, schema = by_topic[topic]
        assert (schema.name, schema.encoding, schema.data) == (official.name, official.encoding, official.data), topic
        assert channel.message_encoding == "protobuf"
    # the names Foxglove's 3D panel looks for, in the descriptor itself
    fields = {f.name for f in _decoder(by_topic["/scene"][1]).DESCRIPTOR.fields}
    assert by_topic["/scene"][1].name == "foxglove.SceneUpdate" and {"entities", "deletions"} <= fields
    assert by_topic["/kaoffline/transition"][1].encoding == "jsonschema"


@pytest.mark.parametrize("env_id", ["FetchSlide-v4", "FetchPush-v4", "FetchReach-v4"])
def test_one_scene_per_step_with_the_dataset_positions(recordings, env_id):
    frames = read_frames(recordings[env_id])
    scenes = _messages(recordings[env_id], "/scene")
    assert len(scenes) == len(frames["index"])  # one SceneUpdate per step
    expected_ns = (frames["episode_index"] * 50 + frames["frame_index"]) * 40_000_000  # 25 fps
    assert [t for t, _ in scenes] == expected_ns.tolist()
    assert [t for t, _ in _messages(recordings[env_id], "/scene/gripper")] == expected_ns.tolist()
    state, goal = frames["observation.state"].astype(np.float64), frames["observation.desired_goal"].astype(np.float64)
    has_object = env_id != "FetchReach-v4"
    for i, (ns, update) in enumerate(scenes):
        e = _entities(update)
        assert set(e) == ({"table", "object", "goal", "gripper"} if has_object else {"table", "goal", "gripper"})
        for entity in e.values():
            assert entity.frame_id == "world"
            assert entity.timestamp.seconds * 1_000_000_000 + entity.timestamp.nanos == ns
        # float32 values widen to doubles exactly
        assert _xyz(e["goal"].spheres[0].pose.position) == goal[i].tolist()
        assert _xyz(e["gripper"].spheres[0].pose.position) == state[i, :3].tolist()
        if has_object:
            (prim,) = e["object"].cylinders if env_id == "FetchSlide-v4" else e["object"].cubes
            assert _xyz(prim.pose.position) == state[i, 3:6].tolist()
    assert len({tuple(_xyz(_entities(u)["gripper"].spheres[0].pose.position)) for _, u in scenes}) > 10  # it moves
    if has_object:
        assert np.ptp(state[:, 3:6], axis=0).max() > 0.01  # the object moved, so the check above can fail


def test_object_orientation_is_the_observed_rotation(recordings):
    import mujoco
    from gymnasium_robotics.utils.rotations import mat2euler

    frames = read_frames(recordings["FetchPush-v4"])
    euler = frames["observation.state"][:, 11:14].astype(np.float64)
    assert np.abs(euler).max() > 1e-3  # the pushed box turned
    for i, (_, update) in enumerate(_messages(recordings["FetchPush-v4"], "/scene")):
        q = _entities(update)["object"].cubes[0].pose.orientation
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, np.array([q.w, q.x, q.y, q.z]))
        np.testing.assert_allclose(mat2euler(mat.reshape(3, 3)), euler[i], atol=1e-6)


@pytest.mark.parametrize(
    "env_id,shape", [("FetchSlide-v4", "cylinders"), ("FetchPush-v4", "cubes"), ("FetchReach-v4", None)]
)
def test_table_and_object_have_the_mujoco_models_geometry(recordings, env_id, shape):
    import mujoco

    from kaoffline.envs import make_env

    m = make_env(env_id).model
    table = int(np.flatnonzero(m.geom_bodyid == m.body("table0").id)[0])
    _, update = _messages(recordings[env_id], "/scene")[0]
    e = _entities(update)
    cube = e["table"].cubes[0]
    np.testing.assert_allclose(_xyz(cube.pose.position), m.body("table0").pos + m.geom_pos[table], atol=1e-12)
    np.testing.assert_allclose(_xyz(cube.size), 2 * m.geom_size[table], atol=1e-12)
    if shape is None:
        assert "object" not in e
        return
    obj = m.geom("object0")
    prims = getattr(e["object"], shape)
    assert len(prims) == 1 and len(e["object"].ListFields()) == 4  # timestamp, frame_id, id, one primitive list
    if shape == "cylinders":
        assert obj.type == mujoco.mjtGeom.mjGEOM_CYLINDER
        r, half = obj.size[:2]
        np.testing.assert_allclose(_xyz(prims[0].size), [2 * r, 2 * r, 2 * half], atol=1e-12)
        assert prims[0].bottom_scale == prims[0].top_scale == 1.0  # a cylinder, not a cone
    else:
        assert obj.type == mujoco.mjtGeom.mjGEOM_BOX
        np.testing.assert_allclose(_xyz(prims[0].size), 2 * obj.size, atol=1e-12)
    # the goal sphere's radius is the env's success threshold
    assert _xyz(e["goal"].spheres[0].size) == [2 * make_env(env_id).distance_threshold] * 3


def test_gripper_fingers_sit_where_the_simulator_has_them(recordings):
    """Replays the recorded actions from the episode's reset seed and compares the finger cubes with
    the finger geoms in MuJoCo (the random policy opens and closes the gripper).

    An observation holds the grip site from the last substep's kinematics but the fingers' current
    joint positions, so the reference is the grip site observed plus the finger's offset from the
    site in kinematics recomputed from the current state."""
    import copy

    import mujoco

    from kaoffline.envs import make_env

    frames = read_frames(recordings["FetchPickAndPlace-v4"])
    assert np.ptp(frames["observation.state"][:, 9]) > 0.01  # the fingers moved
    env = make_env("FetchPickAndPlace-v4")
    obs, _ = env.reset(seed=episode_seeds(SEED, 0)[0])
    m = env.model
    grip = m.site("robot0:grip").id
    fingers = [
        int(np.flatnonzero(m.geom_bodyid == m.body(f"robot0:{side}_gripper_finger_link").id)[0]) for side in "rl"
    ]
    for t, (_, update) in enumerate(_messages(recordings["FetchPickAndPlace-v4"], "/scene")):
        np.testing.assert_allclose(obs["observation"], frames["observation.state"][t], atol=1e-6)  # a faithful replay
        d = copy.copy(env.data)
        mujoco.mj_kinematics(m, d)
        cubes = _entities(update)["gripper"].cubes
        assert len(cubes) == 2
        for cube, g in zip(cubes, fingers):
            expected = frames["observation.state"][t, :3] + (d.geom_xpos[g] - d.site_xpos[grip])
            # the gripper tilts a few degrees under load (its orientation is not observed): ~1 mm
            np.testing.assert_allclose(_xyz(cube.pose.position), expected, atol=2e-3)
            if t == 0:  # at rest the finger box is world-axis aligned: its world extents are the cube's
                half = np.abs(d.geom_xmat[g].reshape(3, 3)) @ m.geom_size[g]
                np.testing.assert_allclose(_xyz(cube.size), 2 * half, atol=2e-4)
        obs, *_ = env.step(frames["action"][t])


def test_a_bad_success_threshold_is_a_one_line_error_before_writing(tmp_path):
    from conftest import ka

    from kaoffline.data import LeRobotWriter, collect_features

    features = collect_features(25)
    rng = np.random.default_rng(0)
    episode = {
        k: (np.zeros((50, 1), bool) if v["dtype"] == "bool" else rng.random((50, *v["shape"])).astype(np.float32))
        for k, v in features.items()
    }
    episode["next.reward"] = -np.ones((50, 1), np.float32)  # in the contract: only the threshold is bad
    LeRobotWriter(
        tmp_path / "src", features, "t/x", meta={"env_id": "FetchPush-v4", "distance_threshold": "far"}
    ).append([episode])
    for dst in (tmp_path / "one.mcap", tmp_path / "folder"):
        r = ka("convert", tmp_path / "src", dst, check=False)
        assert r.returncode == 2, r.stderr
        lines = (r.stdout + r.stderr).strip().splitlines()
        assert len(lines) == 1 and "distance_threshold" in lines[0] and "'far'" in lines[0], lines
        assert not dst.exists() and not list(tmp_path.glob(".*.tmp"))
