"""A random drone on the rescue grid, through the standard Gymnasium API.

Run:  python examples/gym_random_agent.py [--protocol paper] [--map missions/maps/small_demo.txt]
"""

from __future__ import annotations

import argparse

import gymnasium

import sim  # noqa: F401  (registers "QuakeSearch-v0")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--protocol", choices=["mission", "paper"], default="mission")
    ap.add_argument("--map", help="a text picture ('#' obstacle, 'S' start, 'P' patient)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    kwargs = {"gridmap": args.map} if args.map else {}  # default: a map of the paper's distribution
    env = gymnasium.make("QuakeSearch-v0", protocol=args.protocol, render_mode="ansi", **kwargs)
    obs, info = env.reset(seed=args.seed)
    env.action_space.seed(args.seed)  # the random policy is reproducible too

    total, done = 0.0, False
    while not done:
        action = env.action_space.sample()  # 0 up, 1 down, 2 left, 3 right
        obs, reward, terminated, truncated, info = env.step(action)
        total += reward
        done = terminated or truncated  # all found (mission) / step limit reached

    print(env.render())  # D drone, * visited, P patient, p found, # obstacle, S base
    outcome = "all patients found" if terminated else "step limit"
    print(f"{info['step']} steps, {outcome}: return {total}, {info['patients_found']} found")
    env.close()


if __name__ == "__main__":
    main()
