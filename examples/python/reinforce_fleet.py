"""A tiny policy-gradient (REINFORCE) dispatcher on movi.FleetEnv, numpy only.

The agent picks one of a few macro-actions at each decision point: do nothing, or move a
share (10 %, 25 %, 50 %) of the idle vehicles of the most over-supplied regions to the
most under-supplied ones (forecast demand minus idle supply). Its policy is a softmax over
a linear function of three features (time of day, total idle share, total forecast
pressure). A few hundred steps on a small synthetic city show the learning curve: the mean
step reward per episode, against the no-op baseline.

    python examples/python/reinforce_fleet.py [--episodes 20]
"""

import argparse

import numpy as np

import movi

SHARES = [0.0, 0.1, 0.25, 0.5]


def features(obs):
    idle = obs["idle"].ravel()
    gap = obs["forecast_demand"].ravel() - idle
    total = max(idle.sum(), 1.0)
    return np.array([1.0, obs["time_of_day"][0], idle.sum() / 100.0, gap.clip(0).sum() / total])


def flow_for(obs, share, n):
    """Moves `share` of the idle vehicles from surplus to deficit regions."""
    flow = np.zeros((n, n), np.int64)
    if share == 0.0:
        return flow
    idle = obs["idle"].ravel()
    gap = obs["forecast_demand"].ravel() - idle
    sources = np.argsort(gap)[:5]  # most over-supplied
    targets = np.argsort(-gap)[:5]  # most under-supplied
    for s, t in zip(sources, targets):
        if gap[t] > 0 and s != t:
            flow[s, t] = int(idle[s] * share)
    return flow


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--lr", type=float, default=0.05)
    args = ap.parse_args()
    config = {
        "sim": {"duration_min": 240, "warmup_min": 30},
        "fleet": {"size": 150},
        "synthetic": {"weekday_requests": 8000.0},
        "dispatch": {"lambda": 10.0},
    }
    env = movi.FleetEnv(config)
    n = env.n_regions
    rng = np.random.default_rng(0)
    theta = np.zeros((len(SHARES), 4))
    baseline = None
    steps = 0
    print("episode  steps  mean_reward  p(no-op)  reject_rate")
    for ep in range(args.episodes):
        obs, _ = env.reset(seed=ep % 4)
        grads, rewards, p0 = [], [], []
        done = False
        while not done:
            x = features(obs)
            logits = theta @ x
            p = np.exp(logits - logits.max())
            p /= p.sum()
            a = rng.choice(len(SHARES), p=p)
            g = -np.outer(p, x)
            g[a] += x
            obs, r, done, _, info = env.step(flow_for(obs, SHARES[a], n))
            grads.append(g)
            rewards.append(r)
            p0.append(p[0])
            steps += 1
        ret = np.cumsum(rewards[::-1])[::-1]  # reward-to-go
        mean = float(np.mean(rewards))
        baseline = mean if baseline is None else 0.9 * baseline + 0.1 * mean
        scale = np.std(ret) + 1e-6
        for g, G in zip(grads, ret):
            theta += args.lr * g * (G / len(rewards) - baseline) / scale
        rr = info["rejected"] / max(info["requests"], 1)
        print(f"{ep:7d}  {steps:5d}  {mean:11.2f}  {np.mean(p0):8.2f}  {rr:11.3f}")


if __name__ == "__main__":
    main()
