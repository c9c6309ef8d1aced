"""The MCAP data channel /kaoffline/transition, read by the `mcap` package's reader (not by
kaoffline's): every message holds to the JSON schema the file itself carries (checked with
jsonschema), its values are the LeRobot parquet's (read with pyarrow) for the same (episode, frame),
and its log time is the step's time in the recording, (episode * T + frame) / fps."""

import json
from pathlib import Path

import jsonschema
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from kaoffline.collect import CollectConfig, collect

EPISODES, FLUSH, T_LEN = 3, 2, 50
STEP_NS = 40_000_000  # 25 fps: 1 s / 25 = 0.04 s per step
# LeRobot's own columns, and the state at reset, which MCAP recordings leave out (collect/sinks.py)
NOT_IN_MCAP = {"timestamp", "index", "task_index", "complementary_info.initial_sim_state"}


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("transitions") / "push"
    collect(
        CollectConfig(
            env_id="FetchPush-v4",
            out=str(out),
            episodes=EPISODES,
            policy="scripted",
            seed=11,
            noise_std=0.1,
            flush_every=FLUSH,
            format="both",
        ),
        progress=False,
    )
    return out


def _parquet(root: Path) -> pa.Table:
    return pa.concat_tables([pq.read_table(p) for p in sorted((root / "data").glob("chunk-*/file-*.parquet"))])


def _transitions(path: Path) -> list:
    """(schema, channel, message) of every /kaoffline/transition message of one file, in log-time order."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return list(make_reader(f, validate_crcs=True).iter_messages(topics=["/kaoffline/transition"]))


def test_each_message_holds_to_the_files_schema_and_the_parquets_values(recording):
    table = _parquet(recording)
    columns = [c for c in table.column_names if c not in NOT_IN_MCAP]
    rows = {
        (e, t): i for i, (e, t) in enumerate(zip(table["episode_index"].to_pylist(), table["frame_index"].to_pylist()))
    }
    values = {c: table[c].to_pylist() for c in columns}
    files = sorted((recording / "mcap").glob("*.mcap"))
    # one file per flushed batch, named by its first episode
    assert [p.name for p in files] == [f"episodes-{e:06d}.mcap" for e in range(0, EPISODES, FLUSH)]
    seen = []
    for path in files:
        first = int(path.stem.split("-")[1])
        messages = _transitions(path)
        assert len(messages) == T_LEN * min(FLUSH, EPISODES - first), path.name
        schema, channel, _ = messages[0]
        assert (schema.name, schema.encoding, channel.message_encoding) == (
            "kaoffline.Transition",
            "jsonschema",
            "json",
        )
        spec = json.loads(schema.data)
        validator = jsonschema.validators.validator_for(spec)
        validator.check_schema(spec)
        validator = validator(spec)
        assert set(spec["required"]) == set(columns)  # every column of the dataset but those left out, named
        for s, c, message in messages:
            assert (s.id, c.id) == (schema.id, channel.id)
            msg = json.loads(message.data)
            validator.validate(msg)
            e, t = msg["episode_index"], msg["frame_index"]
            assert first <= e < first + FLUSH, (path.name, e)
            # the step's time in the recording: (episode * T + frame) steps of 1/25 s
            assert message.log_time == message.publish_time == (e * T_LEN + t) * STEP_NS
            row = rows[(e, t)]
            assert message.log_time == table["index"][row].as_py() * STEP_NS  # LeRobot's global frame index
            for k in columns:
                want = np.asarray(values[k][row]).reshape(-1)
                got = np.asarray(msg[k]).reshape(-1)
                if want.dtype == bool:
                    assert got.dtype == bool and (got == want).all(), (e, t, k)
                else:
                    # float32 in the parquet (pyarrow widens it to python floats exactly); in JSON the float64
                    # of that float32 (mcap_io's docstring), so the float32s are equal and so are the float64s
                    np.testing.assert_array_equal(
                        got.astype(np.float32), want.astype(np.float32), err_msg=f"{k} at {(e, t)}"
                    )
                    assert got.tolist() == want.astype(np.float32).astype(np.float64).tolist(), (e, t, k)
            seen.append((e, t))
    assert sorted(seen) == sorted(rows) and len(seen) == len(rows) == EPISODES * T_LEN  # each step once
    # hand-worked: episode 2's first step is 100 steps in, 100 * 0.04 s = 4 s
    assert _transitions(files[-1])[0][2].log_time == 4_000_000_000
    # the values moved and the flags take both values, so the comparisons above could fail
    assert np.ptp(np.stack(values["observation.state"]), axis=0).max() > 0.01
    assert set(values["next.done"]) == {True, False}


def test_the_files_schema_refuses_a_message_off_the_contract(recording):
    schema, _, message = _transitions(sorted((recording / "mcap").glob("*.mcap"))[0])[0]
    spec = json.loads(schema.data)
    validator = jsonschema.validators.validator_for(spec)(spec)
    msg = json.loads(message.data)
    validator.validate(msg)
    for bad in (
        {**msg, "action": msg["action"][:3]},  # 3 of 4 values
        {**msg, "observation.state": msg["observation.state"] + [0.0]},  # 26 of 25
        {**msg, "next.success": [1.0]},  # a number for a boolean
        {**msg, "next.reward": ["-1"]},  # a string for a number
        {**msg, "episode_index": 1.5},
        {k: v for k, v in msg.items() if k != "next.observation.achieved_goal"},
    ):
        with pytest.raises(jsonschema.ValidationError):
            validator.validate(bad)
