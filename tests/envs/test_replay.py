"""Exact replay from the recorded state at reset, and null continuations from any step.

The references are what collection recorded (a dataset written by `collect`, read back from
disk), never the replay's own output."""

import json
import shutil
from pathlib import Path

import mujoco
import numpy as np
import pytest
from conftest import load_lerobot

from kaoffline.annotate.continuations import continuation_success, success_after
from kaoffline.collect import CollectConfig, collect, episode_seeds, rollout
from kaoffline.data import read_frames, read_info
from kaoffline.data.replayable import ReplayError, check_replay, load_replayable_episodes
from kaoffline.data.schema import SIM_STATE_KEY
from kaoffline.envs import EnvError, make_env
from kaoffline.envs.replay import episode_states, replay_episode
from kaoffline.policies import make_policy

SAMPLE = Path(__file__).resolve().parents[2] / "datasets/sample-push-ca1"


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    """{env_id: a collected dataset}: 4 noisy scripted episodes of Push and of Slide."""
    root = tmp_path_factory.mktemp("replay")
    out = {}
    for env_id, noise in (("FetchPush-v4", 0.3), ("FetchSlide-v4", 0.1)):
        out[env_id] = root / env_id
        collect(
            CollectConfig(
                env_id=env_id,
                out=str(out[env_id]),
                episodes=4,
                policy="scripted",
                seed=5,
                noise_std=noise,
                flush_every=2,
            ),
            progress=False,
        )
    return out


def _by_episode(root, key):
    f = read_frames(root, columns=[key])
    return f[key].reshape(-1, 50, *f[key].shape[1:])


@pytest.mark.parametrize("env_id", ["FetchPush-v4", "FetchSlide-v4"])
def test_replay_reproduces_every_recorded_column_to_the_bit(datasets, env_id):
    root = datasets[env_id]
    data = load_replayable_episodes(root)
    assert data.env_id == env_id and data.initial_states.shape == (4, 76) and data.initial_states.dtype == np.float64
    rec = {
        k: _by_episode(root, k)
        for k in (
            "observation.state",
            "observation.achieved_goal",
            "next.observation.state",
            "next.observation.achieved_goal",
            "next.reward",
            "next.success",
            "complementary_info.contact",
        )
    }
    env = make_env(env_id)
    for e in range(4):
        r = replay_episode(env_id, "all", data.initial_states[e], data.actions[e], env=env)
        f32 = lambda x: x.astype(np.float32)  # noqa: E731  (the dataset holds the float32 casts)
        np.testing.assert_array_equal(f32(r["observation"][:-1]), rec["observation.state"][e])
        np.testing.assert_array_equal(f32(r["observation"][1:]), rec["next.observation.state"][e])
        np.testing.assert_array_equal(f32(r["achieved_goal"][:-1]), rec["observation.achieved_goal"][e])
        np.testing.assert_array_equal(f32(r["achieved_goal"][1:]), rec["next.observation.achieved_goal"][e])
        np.testing.assert_array_equal(f32(r["reward"]), rec["next.reward"][e, :, 0])
        np.testing.assert_array_equal(r["success"], rec["next.success"][e, :, 0])
        np.testing.assert_array_equal(r["contact"], rec["complementary_info.contact"][e, :, 0])
        check_replay(data, e, r)
    assert rec[
        "complementary_info.contact"
    ].any()  # the episodes touch the object: the replay has something to get wrong


def test_replay_without_the_goal_or_a_wrong_action_does_not_reproduce(datasets):
    """The comparison has power: one action's last bit changes the replay, and check_replay says so."""
    data = load_replayable_episodes(datasets["FetchPush-v4"])
    actions = data.actions[0].copy()
    actions[3, 0] = np.nextafter(actions[3, 0], np.float32(2))
    r = replay_episode("FetchPush-v4", "all", data.initial_states[0], actions)
    assert (r["observation"][5:].astype(np.float32) != data.observation[0, 4:]).any()
    with pytest.raises(ReplayError, match=r"episode 0 replays differently from step \d+ \(another MuJoCo"):
        check_replay(data, 0, r)


def test_the_state_layout_is_mujocos_and_round_trips():
    for env_id in ("FetchReach-v4", "FetchPush-v4", "FetchPickAndPlace-v4", "FetchSlide-v4"):
        env = make_env(env_id, seed=3)
        names = env.sim_state_names()
        spec = env.sim_state_spec
        assert len(names) == env.sim_state_dim == mujoco.mj_stateSize(env.model, spec) + 3
        assert not spec & (mujoco.mjtState.mjSTATE_QFRC_APPLIED | mujoco.mjtState.mjSTATE_XFRC_APPLIED)
        state = env.get_sim_state()
        np.testing.assert_array_equal(
            state[names.index("qpos.0") : names.index("qpos.0") + env.model.nq], env.data.qpos
        )
        np.testing.assert_array_equal(state[-3:], env.goal)
        other = make_env(env_id, seed=4)
        obs = other.set_sim_state(state)
        np.testing.assert_array_equal(other.get_sim_state(), state)
        np.testing.assert_array_equal(obs["observation"], env._observe()["observation"])
        # the forces the state leaves out are the ones no Fetch step writes
        assert not env.data.qfrc_applied.any() and not env.data.xfrc_applied.any()


@pytest.mark.parametrize("env_id", ["FetchPush-v4", "FetchSlide-v4"])
def test_a_state_after_any_step_restores_exactly_and_needs_the_warmstart(env_id):
    env, other = make_env(env_id), make_env(env_id)
    ep = rollout(env, make_policy("scripted", env_id, noise_std=0.1), *episode_seeds(2, 0))
    states = episode_states(env, ep[SIM_STATE_KEY][0], ep["action"])
    warm = env.sim_state_names().index("qacc_warmstart.0")
    zeroed_differs = 0
    for t in (0, 9, 20, 35):
        other.set_sim_state(states[t], t + 1)
        for k in range(t + 1, 50):
            o = other.step(ep["action"][k])[0]["observation"].astype(np.float32)
            np.testing.assert_array_equal(o, ep["next.observation.state"][k], err_msg=f"from t={t}, step {k}")
        cold = states[t].copy()
        cold[warm : warm + env.model.nv] = 0.0
        other.set_sim_state(cold, t + 1)
        replayed = np.array([other.step(ep["action"][k])[0]["observation"] for k in range(t + 1, 50)], np.float32)
        zeroed_differs += (replayed != ep["next.observation.state"][t + 1 :]).any()
    assert zeroed_differs > 0  # without qacc_warmstart the same state replays differently


def test_pick_and_place_replays_from_reset_but_refuses_mid_episode_states():
    env = make_env("FetchPickAndPlace-v4")
    ep = rollout(env, make_policy("random", "FetchPickAndPlace-v4"), *episode_seeds(0, 1))
    r = replay_episode("FetchPickAndPlace-v4", "all", ep[SIM_STATE_KEY][0], ep["action"])
    np.testing.assert_array_equal(r["observation"][1:].astype(np.float32), ep["next.observation.state"])
    with pytest.raises(EnvError, match="not restorable exactly"):
        env.set_sim_state(ep[SIM_STATE_KEY][0], 5)
    with pytest.raises(EnvError, match="exact only in Reach, Push and Slide"):
        success_after(env, ep[SIM_STATE_KEY][0], ep["action"], True)


def test_datasets_without_the_state_name_it_and_the_collect_command(tmp_path):
    """The committed sample predates the state: replay refuses in one line, reading still works."""
    assert SIM_STATE_KEY not in read_info(SAMPLE)["features"]
    assert len(read_frames(SAMPLE, columns=["action"])["action"]) > 0
    with pytest.raises(ReplayError) as e:
        load_replayable_episodes(SAMPLE)
    msg = str(e.value)
    assert "\n" not in msg and f"no {SIM_STATE_KEY!r} feature" in msg and "meta/info.json" in msg
    meta = json.loads((SAMPLE / "meta/kaoffline.json").read_text())
    episodes = read_info(SAMPLE)["total_episodes"]
    assert (
        f"`ka collect --env FetchPush-v4 --policy scripted --noise-std 0.3 --seed 11 --episodes {episodes} --out DIR`"
        in msg
    ), msg
    assert meta["behaviour_policy"]["noise_std"] == 0.3 and meta["seed"] == 11


def test_a_float32_state_or_another_layout_is_refused(datasets, tmp_path):
    src = datasets["FetchPush-v4"]
    for change, match in (
        (lambda f: f.update(dtype="float32"), r"is float32\(76,\), expected float64\(76,\)"),
        (lambda f: f.update(names=["x"] * 76), "another value layout than this MuJoCo's"),
    ):
        dst = tmp_path / match[:8].replace(" ", "_").replace("\\", "")
        shutil.copytree(src, dst)
        info = json.loads((dst / "meta/info.json").read_text())
        change(info["features"][SIM_STATE_KEY])
        (dst / "meta/info.json").write_text(json.dumps(info))
        with pytest.raises(ReplayError, match=match):
            load_replayable_episodes(dst)


def test_lerobot_loads_the_state_and_its_tools_keep_it_with_its_episode(datasets, tmp_path):
    from lerobot.datasets import dataset_tools as dt

    src = datasets["FetchSlide-v4"]
    data = load_replayable_episodes(src)
    ds = load_lerobot(src)
    # LeRobot's items (and `datasets`' numpy format) give float32; its Arrow table holds the float64 values
    np.testing.assert_array_equal(ds[3 * 50 + 7][SIM_STATE_KEY].numpy(), data.initial_states[3].astype(np.float32))
    column = ds.hf_dataset.with_format("arrow")[:][SIM_STATE_KEY].combine_chunks()
    assert str(column.type.value_type) == "double"
    np.testing.assert_array_equal(column.flatten().to_numpy().reshape(-1, 76)[3 * 50 + 7], data.initial_states[3])
    kept = dt.delete_episodes(ds, [0, 2], output_dir=tmp_path / "deleted", repo_id="kaoffline/deleted")
    assert kept.num_episodes == 2
    merged = dt.merge_datasets(
        [load_lerobot(tmp_path / "deleted"), load_lerobot(datasets["FetchSlide-v4"])],
        "kaoffline/merged",
        output_dir=tmp_path / "merged",
    )
    assert merged.num_episodes == 6
    for root, rows in ((tmp_path / "deleted", [1, 3]), (tmp_path / "merged", [1, 3, 0, 1, 2, 3])):
        shutil.copy(
            src / "meta/kaoffline.json", root / "meta/kaoffline.json"
        )  # LeRobot's tools keep only their own meta
        got = load_replayable_episodes(root)
        np.testing.assert_array_equal(got.initial_states, data.initial_states[rows])
        env = make_env("FetchSlide-v4")
        for e in range(len(rows)):
            check_replay(got, e, replay_episode("FetchSlide-v4", "all", got.initial_states[e], got.actions[e], env=env))


# -- continuations ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def scanned():
    """Successful scripted episodes of Slide and Push, every t scanned with and without the early stop."""
    out = []
    for env_id, noise, n in (("FetchSlide-v4", 0.0, 2), ("FetchSlide-v4", 0.05, 1), ("FetchPush-v4", 0.3, 2)):
        env, policy = make_env(env_id), make_policy("scripted", env_id, noise_std=noise)
        found, i = 0, 0
        while found < n:
            ep = rollout(env, policy, *episode_seeds(9, i))
            i += 1
            if not ep["next.success"][-1, 0]:
                continue
            found += 1
            args = (env, ep[SIM_STATE_KEY][0], ep["action"], True)
            out.append(
                (
                    env_id,
                    ep,
                    args,
                    success_after(*args, search="scan", early_exit=False),
                    success_after(*args, search="scan"),
                )
            )
    return out


def test_the_early_stop_gives_the_full_rollouts_outcome_at_every_step(scanned):
    saved = 0
    for env_id, _, _, full, early in scanned:
        for kind in full:
            np.testing.assert_array_equal(
                early[kind].success_after, full[kind].success_after, err_msg=f"{env_id} {kind}"
            )
            saved += full[kind].steps - early[kind].steps
        assert full["hold"].steps == sum(range(1, 50))  # every continuation ran to the last step
    assert saved > 0


def test_a_box_rocked_onto_its_edge_is_not_taken_for_settled(monkeypatch):
    """Push episode 99 of seed 1: lifting out at t=16 tips the box, which is slow at the top of its
    swing, then falls back into the goal; without the rest-height check the early stop said failure."""
    import kaoffline.annotate.continuations as continuations

    env = make_env("FetchPush-v4")
    ep = rollout(env, make_policy("scripted", "FetchPush-v4"), *episode_seeds(1, 99))
    state = episode_states(env, ep[SIM_STATE_KEY][0], ep["action"])[16]
    full = continuation_success(env, state, 17, "lift", early_exit=False)
    assert full == (True, 33) and continuation_success(env, state, 17, "lift")[0] is True
    monkeypatch.setattr(continuations, "REST_HEIGHT_M", np.inf)
    assert continuation_success(env, state, 17, "lift")[0] is False


def test_continuations_end_as_a_plain_step_loop_does(scanned):
    """continuation_success against FetchEnv.step driven by hand from a replayed state."""
    env_id, ep, (env, state, actions, _), full, _ = scanned[0]
    other = make_env(env_id)
    for t in (5, 20, 40):
        other.set_sim_state(state)
        for a in actions[: t + 1]:
            other.step(a)
        for kind, action in (("hold", np.zeros(4, np.float32)), ("lift", np.array([0, 0, 1, 0], np.float32))):
            other_state = other.get_sim_state()
            for _ in range(49 - t):
                *_, info = other.step(action)
            assert bool(full[kind].success_after[t]) == (info["is_success"] if t < 49 else ep["next.success"][-1, 0])
            assert continuation_success(env, other_state, t + 1, kind, early_exit=False)[0] == info["is_success"]
            other.set_sim_state(other_state, t + 1)


def test_searches_find_the_scans_earliest_success(scanned):
    from kaoffline.credit.decisive import decisive_step

    for env_id, _, args, full, early in scanned:
        for kind in full:
            d = decisive_step(full[kind].success_after.astype(bool))
            assert d.step is not None and early[kind].step == d.step
            first = success_after(*args, kinds=(kind,), search="first")[kind]
            assert first.step == d.step and (first.success_after[d.step + 1 : -1] == -1).all()  # [-1]: the episode
            assert (first.success_after[: d.step] == 0).all()
            if d.monotone:
                assert success_after(*args, kinds=(kind,), search="bisect")[kind].step == d.step


def test_bad_search_requests():
    env = make_env("FetchPush-v4", seed=0)
    state, actions = env.get_sim_state(), np.zeros((50, 4), np.float32)
    with pytest.raises(EnvError, match="search 'all': expected one of scan, first, bisect"):
        success_after(env, state, actions, True, search="all")
    with pytest.raises(EnvError, match="continuation 'drop': expected one of hold, lift"):
        success_after(env, state, actions, True, kinds=("drop",))
    with pytest.raises(EnvError, match=r"simulator state of shape \(3,\): expected \(76,\)"):
        env.set_sim_state(np.zeros(3))
