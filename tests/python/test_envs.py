"""movi.FleetEnv (Gymnasium) and movi.VehicleAgentsEnv (PettingZoo)."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

import movi
from conftest import small_config


def short():
    return small_config(sim={"duration_min": 90, "warmup_min": 30})


def episode(env, seed, policy):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    done = False
    while not done:
        obs, r, done, trunc, info = env.step(policy(obs))
        out.append((obs, r, info))
    return out


def same(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    return a == b


def test_fleet_env_passes_check_env():
    env = movi.FleetEnv(short())
    check_env(env, skip_render_check=True)


def test_same_seed_same_episode_bitwise():
    env = movi.FleetEnv(short())
    n = env.n_regions

    def spread(obs):
        # Moves one vehicle from each of the three idlest-heavy regions to the next region.
        flow = np.zeros((n, n), np.int64)
        idle = obs["idle"].ravel()
        for i in np.argsort(-idle)[:3]:
            flow[i, (i + 1) % n] = 1
        return flow

    a = episode(env, 5, spread)
    b = episode(env, 5, spread)
    assert same(a, b)
    c = episode(env, 6, spread)
    assert not same(a, c)
    assert sum(i["moves"] for _, _, i in a[1:]) > 0


def test_a_cloned_state_replays_the_same_rollout():
    env = movi.FleetEnv(short())
    n = env.n_regions

    def spread(obs):
        flow = np.zeros((n, n), np.int64)
        idle = obs["idle"].ravel()
        for i in np.argsort(-idle)[:2]:
            flow[i, (i + 1) % n] = 1
        return flow

    obs, _ = env.reset(seed=3)
    for _ in range(3):
        obs, *_ = env.step(spread(obs))
    state = env.clone_state()

    def rollout(obs):
        out, done = [], False
        while not done:
            obs, r, done, trunc, info = env.step(spread(obs))
            out.append((obs, r, info))
        return out

    first = rollout(obs)
    env.restore_state(state)
    assert same(first, rollout(obs))
    with pytest.raises(gym.error.ResetNeeded):
        env.clone_state()

    # Another configuration's environment refuses the state, naming the difference.
    other = movi.FleetEnv(
        small_config(sim={"duration_min": 90, "warmup_min": 30}, fleet={"size": 81})
    )
    other.reset(seed=3)
    with pytest.raises((movi.MoviError, movi.ConfigError), match="fleet.size"):
        other.restore_state(state)
    with pytest.raises((movi.MoviError, movi.ConfigError), match="snapshot"):
        other.restore_state(b"not a snapshot at all")


def test_fleet_env_counts_what_cannot_be_carried_out():
    env = movi.FleetEnv(short())
    obs, _ = env.reset(seed=1)
    n = env.n_regions
    idle = obs["idle"].ravel()
    i = int(np.argmax(idle))
    flow = np.zeros((n, n))
    flow[i, (i + 1) % n] = idle[i] + 5  # five more than region i has idle
    _, reward, _, _, info = env.step(flow)
    assert info["invalid_commands"] >= 5
    assert info["moves"] <= idle[i]
    assert isinstance(reward, float)


def test_fleet_env_bad_actions_raise_value_error():
    env = movi.FleetEnv(short())
    env.reset(seed=1)
    n = env.n_regions
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((n, n + 1)))
    bad = np.zeros((n, n))
    bad[0, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        env.step(bad)
    with pytest.raises(ValueError, match="negative"):
        env.step(-np.ones((n, n)))
    with pytest.raises(ValueError, match="dtype"):
        env.step(np.full((n, n), "a"))


def test_step_after_termination_needs_reset():
    env = movi.FleetEnv(short())
    with pytest.raises(gym.error.ResetNeeded):
        env.step(env.noop())
    episode(env, 2, lambda o: env.noop())
    with pytest.raises(gym.error.ResetNeeded):
        env.step(env.noop())


def test_noop_fleet_episode_matches_the_run_without_dispatch():
    config = short()
    env = movi.FleetEnv(config)
    steps = episode(env, config["seed"], lambda o: env.noop())
    last = steps[-1][2]
    s = movi.run(config).summary.row(0, named=True)
    assert last["requests"] == s["requests"]
    assert last["accepted"] == s["accepted"]
    # No moves: the return is λ × every request matched in the window.
    assert sum(i["moves"] for _, _, i in steps[1:]) == 0
    assert sum(r for _, r, _ in steps[1:]) == pytest.approx(20.0 * s["accepted"])


def test_vehicle_agents_pass_parallel_api_test():
    env = movi.VehicleAgentsEnv(small_config(sim={"duration_min": 60, "warmup_min": 30}))
    parallel_api_test(env, num_cycles=1000)


def test_vehicle_agents_observe_the_dqn_planes():
    env = movi.VehicleAgentsEnv(small_config(sim={"duration_min": 60, "warmup_min": 30}))
    obs, infos = env.reset(seed=3)
    due = [a for a in env.agents if infos[a]["due"]]
    assert due
    o = obs[due[0]]
    assert o["main"].shape == (15, 23, 23) and o["main"].dtype == np.float32
    assert o["aux"].shape == (11, 15, 15)
    assert o["action_mask"][112] == 1
    # Auxiliary plane 4 marks the stay move, plane 10 is the sensible mask itself.
    assert o["aux"][4].ravel()[112] == 1.0
    assert (o["aux"][10].ravel() == o["action_mask"]).all()
    # A masked move is counted and the vehicle stays.
    masked = int(np.flatnonzero(o["action_mask"] == 0)[0])
    _, _, _, _, infos = env.step({due[0]: masked})
    assert next(iter(infos.values()))["invalid_commands"] >= 1


def test_fleet_env_observes_the_vehicle_table():
    env = movi.FleetEnv(short())
    obs, _ = env.reset(seed=1)
    v = obs["vehicles"]
    n = env.n_vehicles
    assert (v["id"] == np.arange(n)).all() and v["id"].dtype == np.uint32
    assert v["position"].shape == (n, 2) and v["position"].dtype == np.float32
    # Each vehicle's region: the idle map counts the idle ones by it.
    counts = np.bincount(v["region"][v["state"] == 0], minlength=env.n_regions)
    assert (counts.reshape(env.rows, env.cols) == obs["idle"]).all()
    assert set(np.unique(v["state"]).tolist()) <= {0, 1, 2, 3}
    idle = v["state"] == 0
    assert int(idle.sum()) == int(obs["idle"].sum())
    # Busy vehicles are free later than idle ones, which are free now.
    assert (v["available_at"][~idle] >= v["available_at"][idle].max()).all()
    assert env.observation_space.contains(obs)


def test_fleet_env_with_vehicle_targets_passes_check_env():
    env = movi.FleetEnv(short(), action="targets")
    assert env.action_space.shape == (env.n_vehicles,)
    check_env(env, skip_render_check=True)
    with pytest.raises(ValueError, match="action"):
        movi.FleetEnv(short(), action="flows")


def test_vehicle_targets_move_idle_vehicles_and_count_busy_ones():
    env = movi.FleetEnv(short(), action="targets")
    obs, _ = env.reset(seed=1)
    v = obs["vehicles"]
    idle = np.flatnonzero(v["state"] == 0)
    busy = np.flatnonzero(v["state"] >= 2)
    assert idle.size and busy.size
    k = int(idle[0])
    # Another region holding an idle vehicle: one the roads reach.
    other = next(int(v["region"][j]) for j in idle if v["region"][j] != v["region"][k])
    a = env.noop()
    a[k] = other
    a[int(busy[0])] = other if v["region"][busy[0]] != other else int(v["region"][k])
    a[int(idle[1])] = v["region"][idle[1]]  # its own region: it stays
    obs, _, _, _, info = env.step(a)
    assert info["moves"] == 2 and info["invalid_commands"] == 1, info
    assert info["dispatches"] >= 1
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(env.n_vehicles + 1, np.int64))
    with pytest.raises(ValueError, match="region ids"):
        env.step(np.full(env.n_vehicles, env.NO_ORDER + 1, np.int64))


def test_vehicle_targets_no_order_is_the_flow_noop():
    config = short()
    targets = movi.FleetEnv(config, action="targets")
    a = episode(targets, 4, lambda o: targets.noop())
    flow = movi.FleetEnv(config)
    b = episode(flow, 4, lambda o: flow.noop())
    assert same(a, b)


def test_vehicle_agents_sequential_pass_parallel_api_test():
    env = movi.VehicleAgentsEnv(
        small_config(sim={"duration_min": 45, "warmup_min": 30}), sequential=True
    )
    parallel_api_test(env, num_cycles=1000)


def least_supply_15(o):
    """The sensible move (not staying) to the region with the fewest vehicles free within
    15 minutes (plane 2, the supply_15 crop; the lowest move index on ties)."""
    crop = o["main"][2, 4:19, 4:19].ravel()
    ok = o["action_mask"].astype(bool).copy()
    ok[112] = False
    if not ok.any():
        return 112
    return int(np.flatnonzero(ok)[np.argmin(crop[ok])])


def first_tick(env, seed):
    """(vehicle, its observation, its action) of the first tick's deciders, in order."""
    obs, infos = env.reset(seed=seed)
    out = []
    while True:
        due = [a for a in env.agents if infos[a]["due"]]
        acts = {a: least_supply_15(obs[a]) for a in due}
        out += [(a, obs[a], acts[a]) for a in due]
        obs, _, _, _, infos = env.step(acts)
        if next(iter(infos.values()))["tick_done"]:
            return out


def test_sequential_agents_see_the_moves_before_them():
    config = small_config(sim={"duration_min": 45, "warmup_min": 30})
    par = first_tick(movi.VehicleAgentsEnv(config), 3)
    seq = first_tick(movi.VehicleAgentsEnv(config, sequential=True), 3)
    assert [a for a, _, _ in par] == [a for a, _, _ in seq]
    assert len(seq) > 10
    # The first decider sees the same planes either way; the later ones see the moves
    # made before them, so two vehicles of one region competing for the emptiest
    # neighbour choose alike in parallel but not in turn.
    assert same(par[0][1], seq[0][1]) and par[0][2] == seq[0][2]
    assert any(not same(p[1], s[1]) for p, s in zip(par, seq))
    assert [p[2] for p in par] != [s[2] for s in seq]
