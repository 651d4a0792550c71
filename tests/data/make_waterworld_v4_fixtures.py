"""Records PettingZoo waterworld_v4's behaviour for tests/test_waterworld_v4.py.

Run with PettingZoo 1.25.0 and pymunk 6 first on the path (waterworld_v4 left PettingZoo after
1.25; its physics needs pymunk < 7)::

    python -m pip install --no-deps --target /tmp/pz_ww4 pettingzoo==1.25.0 "pymunk>=6,<7"
    PYTHONPATH=/tmp/pz_ww4 python tests/data/make_waterworld_v4_fixtures.py [--episodes 120]

It writes two JSON files next to itself:

* ``waterworld_v4_scenes.json``: scripted scenes (one food item bouncing off a wall, one off
  the obstacle, a pursuer thrusting into a wall, two pursuers capturing food with n_coop 2):
  the env options, the state set after reset, the actions, and per step the state, rewards and
  observations;
* ``waterworld_v4_stats.json``: per-episode statistics of the default env under the zero,
  random and fixed-direction policies (food captures, poisonings, team return, wall and
  obstacle contact begins), one value per episode.
"""

from __future__ import annotations

import argparse
import inspect
import json
import sys
from pathlib import Path

import numpy as np
import pymunk
from pettingzoo.sisl import waterworld_v4

HERE = Path(__file__).resolve().parent
SCALE = 750.0
N_STEPS = 50
OBS_STEPS = {0, 1, 2, 5, 10, 15, 20, 25, 30, 35, 40, 45, 49}

# Scenes: env options, the state after reset (arena units, velocities per second; None keeps
# what reset drew) and a function step -> action per pursuer.
SCENES = {
    "food_off_wall": dict(
        options=dict(n_pursuers=1, n_evaders=1, n_poisons=1),
        pursuers=[((0.8, 0.8), (0.0, 0.0))],
        food=[((0.12, 0.45), (-0.1, 0.03))],
        poison=[((0.97, 0.03), (0.0, 0.0))],
        actions=lambda t: [(0.0, 0.0)],
    ),
    "food_off_obstacle": dict(
        options=dict(n_pursuers=1, n_evaders=1, n_poisons=1),
        pursuers=[((0.9, 0.9), (0.0, 0.0))],
        food=[((0.22, 0.53), (0.1, 0.0))],
        poison=[((0.97, 0.03), (0.0, 0.0))],
        actions=lambda t: [(0.0, 0.0)],
    ),
    "pursuer_into_wall": dict(
        options=dict(n_pursuers=1, n_evaders=1, n_poisons=1),
        pursuers=[((0.85, 0.3), (0.0, 0.0))],
        food=[((0.1, 0.9), (0.0, 0.0))],
        poison=[((0.1, 0.1), (0.0, 0.0))],
        actions=lambda t: [(1.0, 0.25)],
    ),
    "capture_n_coop_2": dict(
        options=dict(n_pursuers=2, n_evaders=1, n_poisons=1, n_coop=2),
        pursuers=[((0.40, 0.15), (0.0, 0.0)), ((0.62, 0.15), (0.0, 0.0))],
        food=[((0.5, 0.15), (0.0, 0.0))],
        poison=[((0.97, 0.97), (0.0, 0.0))],
        # Both drift in and stop on the food (touching from different steps), the second
        # leaves first (the capture), then the first.
        actions=lambda t: [
            {0: (0.1, 0.0), 20: (-0.1, 0.0), 40: (-0.2, 0.0)}.get(t, (0.0, 0.0)),
            {0: (-0.1, 0.0), 26: (0.1, 0.0), 32: (0.2, 0.0)}.get(t, (0.0, 0.0)),
        ],
    ),
}


def rounded(values) -> list[float]:
    """Observations to 1e-7 (they are float32), which keeps the fixture small."""
    return np.round(np.asarray(values, np.float64), 7).tolist()


def base_env(par):
    return par.aec_env.unwrapped.env


def set_bodies(bodies, values):
    for body_owner, (pos, vel) in zip(bodies, values, strict=True):
        body_owner.body.position = (pos[0] * SCALE, pos[1] * SCALE)
        body_owner.body.velocity = (vel[0] * SCALE, vel[1] * SCALE)


def state_of(base) -> dict:
    def group(objs):
        return [
            [
                o.body.position.x / SCALE,
                o.body.position.y / SCALE,
                o.body.velocity.x / SCALE,
                o.body.velocity.y / SCALE,
            ]
            for o in objs
        ]

    return {
        "pursuers": group(base.pursuers),
        "food": group(base.evaders),
        "poison": group(base.poisons),
    }


def record_scene(name: str, scene: dict) -> dict:
    par = waterworld_v4.parallel_env(**scene["options"])
    par.reset(seed=0)
    base = base_env(par)
    set_bodies(base.pursuers, scene["pursuers"])
    set_bodies(base.evaders, scene["food"])
    set_bodies(base.poisons, scene["poison"])
    obs0 = base.observe_list()
    steps = []
    for t in range(N_STEPS):
        acts = scene["actions"](t)
        actions = {a: np.asarray(acts[i], np.float32) for i, a in enumerate(par.agents)}
        obs, rewards, _, _, _ = par.step(actions)
        steps.append(
            {
                "state": state_of(base),
                "rewards": [float(rewards[a]) for a in par.possible_agents],
                # Observations of a few steps only, which keeps the fixture small.
                "obs": [rounded(obs[a]) for a in par.possible_agents] if t in OBS_STEPS else None,
            }
        )
    par.close()
    return {
        "options": scene["options"],
        "initial": {
            "obstacle": [0.5, 0.5],
            "pursuers": [list(p) + list(v) for p, v in scene["pursuers"]],
            "food": [list(p) + list(v) for p, v in scene["food"]],
            "poison": [list(p) + list(v) for p, v in scene["poison"]],
        },
        "initial_obs": [rounded(o) for o in obs0],
        "actions": [[list(a) for a in scene["actions"](t)] for t in range(N_STEPS)],
        "steps": steps,
    }


class Counters:
    """Food captures, poisonings and wall / obstacle contact begins of one episode."""

    def __init__(self, base) -> None:
        self.base = base
        self.food = self.poison = self.wall = self.obstacle = 0
        separate = base.pursuer_evader_separate_callback
        poison_begin = base.pursuer_poison_begin_callback

        def counting_separate(arbiter, space, data):
            if arbiter.shapes[1].counter >= base.n_coop:
                self.food += 1
            return separate(arbiter, space, data)

        def counting_poison(arbiter, space, data):
            self.poison += 1
            return poison_begin(arbiter, space, data)

        # add_handlers (in reset) reads these attributes, so they count from the next reset.
        base.pursuer_evader_separate_callback = counting_separate
        base.pursuer_poison_begin_callback = counting_poison

    def watch_static_contacts(self) -> None:
        """Counts contacts begun between a moving object and a wall or the obstacle (called
        after every reset, which builds a new space)."""
        base = self.base

        def begin(arbiter, space, data):
            a, b = arbiter.shapes
            other = b if a.body.body_type == pymunk.Body.DYNAMIC else a
            if isinstance(other, pymunk.Segment):
                self.wall += 1
            else:
                self.obstacle += 1
            return True

        for objs in (base.pursuers, base.evaders, base.poisons):
            for o in objs:
                base.space.add_wildcard_collision_handler(o.shape.collision_type).begin = begin

    def clear(self) -> None:
        self.food = self.poison = self.wall = self.obstacle = 0


def policies(rng: np.random.Generator):
    return {
        "zero": lambda n: np.zeros((n, 2), np.float32),
        "random": lambda n: rng.uniform(-1.0, 1.0, (n, 2)).astype(np.float32),
        "fixed": lambda n: np.tile(np.asarray([[0.6, 0.3]], np.float32), (n, 1)),
    }


def record_stats(episodes: int) -> dict:
    out = {}
    rng = np.random.default_rng(12345)
    for name, policy in policies(rng).items():
        par = waterworld_v4.parallel_env()
        counters = Counters(base_env(par))
        rows = {k: [] for k in ("food", "poison", "return", "wall_bounces", "obstacle_bounces")}
        for ep in range(episodes):
            par.reset(seed=1000 + ep)
            counters.clear()
            counters.watch_static_contacts()
            total = 0.0
            while par.agents:
                acts = policy(len(par.agents))
                _, rewards, _, _, _ = par.step(dict(zip(par.agents, acts, strict=True)))
                total += float(sum(rewards.values()))
            rows["food"].append(counters.food)
            rows["poison"].append(counters.poison)
            rows["return"].append(total)
            rows["wall_bounces"].append(counters.wall)
            rows["obstacle_bounces"].append(counters.obstacle)
        par.close()
        out[name] = rows
        print(name, {k: float(np.mean(v)) for k, v in rows.items()}, file=sys.stderr)
    return out


def defaults() -> dict:
    """waterworld_v4's constructor options and their defaults."""
    from pettingzoo.sisl.waterworld.waterworld_base import WaterworldBase

    params = inspect.signature(WaterworldBase.__init__).parameters.values()
    skip = {"self", "render_mode", "FPS"}
    return {p.name: p.default for p in params if p.name not in skip}


def frame_shape() -> list[int]:
    par = waterworld_v4.parallel_env(render_mode="rgb_array")
    par.reset(seed=0)
    shape = list(par.render().shape)
    par.close()
    return shape


def space_of(space) -> dict:
    return {
        "low": float(space.low.min()),
        "high": float(space.high.max()),
        "shape": list(space.shape),
        "dtype": str(space.dtype),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=120)
    parser.add_argument("--only", choices=("scenes", "stats"))
    args = parser.parse_args()
    import pettingzoo

    meta = {"pettingzoo": pettingzoo.__version__, "pymunk": pymunk.version}
    if args.only != "stats":
        scenes = {name: record_scene(name, scene) for name, scene in SCENES.items()}
        par = waterworld_v4.parallel_env()
        par.reset(seed=0)
        agent = par.possible_agents[0]
        env_info = {
            "defaults": defaults(),
            "observation_space": space_of(par.observation_space(agent)),
            "action_space": space_of(par.action_space(agent)),
            "agents": par.possible_agents,
            "metadata": {k: par.metadata[k] for k in ("name", "render_fps", "is_parallelizable")},
            "frame_shape": frame_shape(),
        }
        par.close()
        text = json.dumps({**meta, "env": env_info, "scenes": scenes})
        (HERE / "waterworld_v4_scenes.json").write_text(text)
    if args.only != "scenes":
        stats = {"episodes": args.episodes, "policies": record_stats(args.episodes)}
        (HERE / "waterworld_v4_stats.json").write_text(json.dumps({**meta, **stats}, indent=1))


if __name__ == "__main__":
    main()
