"""Slow, plainly written reference implementation of the Waterworld task.

This module exists only for testing.  The lockstep parity test seeds it and the fast C++ kernel
with the same ``(seed, env_index)``, drives both with the same actions, and compares positions,
velocities, observations, rewards, catch counts and episode flags.  It mirrors section 2
(Waterworld) of ``shared/spec/ENVIRONMENTS.md`` as refined by the project's decisions: the REF
quirks are flags (``ref_corner_bounce``, ``ref_sensor_radius``, ``ref_obstacle_no_pushout``,
``reset_advances_one_step``), the team reward is either the REF event sum or the mean of the
local rewards (``team_reward_sum``), and actions may be clipped (``clip_actions``).

The random numbers come from :class:`Rng`, a bit-exact port of the ``Rng`` class in
``csrc/common.hpp`` (xoshiro256** seeded through splitmix64), drawn in exactly the kernel's order:
obstacle, pursuers, food, poison at reset, then caught food and caught poison at each step.

Float semantics: the kernel stores float config values as float32, so each float config value is
rounded through float32 once; everything else is computed in float64 (Python floats) with the
operation order written out below, using ``math.sqrt``/``math.cos``/``math.sin``, so that results
match the kernel bit for bit.  Observation entries are cast to float32 at the end.

Everything is written as plain loops over agents, objects and rays, so that each rule can be
checked by reading it.  Speed does not matter here.
"""

import math

import numpy as np

MASK64 = 0xFFFFFFFFFFFFFFFF

INT_KEYS = ("n_pursuers", "n_evaders", "n_poison", "n_coop", "n_sensors", "max_cycles")
FLOAT_KEYS = (
    "sensor_range",
    "radius",
    "obstacle_radius",
    "obstacle_x",
    "obstacle_y",
    "food_reward",
    "poison_reward",
    "encounter_reward",
    "control_penalty",
    "action_scale",
    "evader_speed",
    "poison_speed",
    "local_ratio",
)
BOOL_KEYS = (
    "random_obstacle",
    "speed_features",
    "include_id",
    "team_reward_sum",
    "reset_advances_one_step",
    "ref_corner_bounce",
    "ref_sensor_radius",
    "ref_obstacle_no_pushout",
    "clip_actions",
)

# Maximum number of rejection-sampling attempts when placing an object away from the obstacle.
MAX_PLACE_TRIES = 100000


def as_float32_value(v):
    """Round a config value through float32, as the kernel stores it, and return a Python float."""
    return float(np.float32(v))


# --------------------------------------------------------------------------------------------------
# RNG (bit-exact port of csrc/common.hpp)
# --------------------------------------------------------------------------------------------------


def splitmix64(state):
    """One splitmix64 step: return ``(new_state, output)``, all arithmetic modulo 2**64."""
    state = (state + 0x9E3779B97F4A7C15) & MASK64
    z = state
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK64
    return state, z ^ (z >> 31)


def rotl64(x, k):
    """Rotate the 64-bit word ``x`` left by ``k`` bits (0 < k < 64)."""
    return ((x << k) | (x >> (64 - k))) & MASK64


class Rng:
    """xoshiro256** seeded from ``(seed, env_index)``, exactly like the kernel's ``Rng``."""

    def __init__(self, seed, env_index):
        sm = (int(seed) & MASK64) ^ ((0xD1B54A32D192ED03 * (int(env_index) + 1)) & MASK64)
        sm, _ = splitmix64(sm)  # discarded: decorrelates nearby (seed, index) pairs
        self.s = [0, 0, 0, 0]
        for w in range(4):
            sm, out = splitmix64(sm)
            self.s[w] = out

    def next(self):
        """Next raw 64-bit output."""
        s = self.s
        result = (rotl64((s[1] * 5) & MASK64, 7) * 9) & MASK64
        t = (s[1] << 17) & MASK64
        s[2] ^= s[0]
        s[3] ^= s[1]
        s[1] ^= s[2]
        s[0] ^= s[3]
        s[2] ^= t
        s[3] = rotl64(s[3], 45)
        return result

    def uniform(self):
        """Uniform float in [0, 1) from the top 53 bits of one draw (exact in a Python float)."""
        return float(self.next() >> 11) * (2.0**-53)

    def uniform_range(self, lo, hi):
        """Uniform float in [lo, hi): ``lo + (hi - lo) * uniform()``."""
        return lo + (hi - lo) * self.uniform()


# --------------------------------------------------------------------------------------------------
# Geometry helpers
# --------------------------------------------------------------------------------------------------


def ray_directions(n_sensors):
    """Unit vectors of the ``n_sensors`` rays, evenly spaced from angle 0 (counter-clockwise)."""
    rays = []
    for k in range(n_sensors):
        angle = 2 * math.pi * k / n_sensors
        rays.append((math.cos(angle), math.sin(angle)))
    return rays


def distance(dx, dy):
    """Euclidean length of (dx, dy), computed as ``sqrt(dx*dx + dy*dy)``."""
    return math.sqrt(dx * dx + dy * dy)


# --------------------------------------------------------------------------------------------------
# Environment
# --------------------------------------------------------------------------------------------------


class ReferenceWaterworld:
    """One Waterworld environment with its own RNG stream.

    Attributes kept current (float64 arrays): ``obstacle`` (2,), ``pursuer_pos``/``pursuer_vel``
    (n_p, 2), ``food_pos``/``food_vel`` (n_f, 2), ``poison_pos``/``poison_vel`` (n_q, 2); and
    ``step_count`` (steps since reset, int).
    """

    def __init__(self, config, seed, env_index):
        # ---- configuration ----
        for key in INT_KEYS:
            setattr(self, key, int(config[key]))
        for key in FLOAT_KEYS:
            setattr(self, key, as_float32_value(config[key]))
        for key in BOOL_KEYS:
            setattr(self, key, bool(config[key]))
        self.n_food = self.n_evaders

        # ---- radii ----
        self.r_pursuer = self.radius
        self.r_food = 2 * self.radius
        self.r_poison = 0.75 * self.radius
        self.r_obstacle = self.obstacle_radius

        # ---- observation layout ----
        K = self.n_sensors
        base = 7 * K if self.speed_features else 4 * K
        self.obs_dim = base + 2 + (1 if self.include_id else 0)
        self.rays = ray_directions(K)

        # ---- state ----
        self.rng = Rng(seed, env_index)
        self.obstacle = np.zeros(2, dtype=np.float64)
        self.pursuer_pos = np.zeros((self.n_pursuers, 2), dtype=np.float64)
        self.pursuer_vel = np.zeros((self.n_pursuers, 2), dtype=np.float64)
        self.food_pos = np.zeros((self.n_food, 2), dtype=np.float64)
        self.food_vel = np.zeros((self.n_food, 2), dtype=np.float64)
        self.poison_pos = np.zeros((self.n_poison, 2), dtype=np.float64)
        self.poison_vel = np.zeros((self.n_poison, 2), dtype=np.float64)
        self.step_count = 0
        self.initial_obs = self.reset()  # the kernel resets at construction too

    # ---------------------------------------------------------------- spawning

    def place(self, rr):
        """Rejection-sample a position whose distance to the obstacle centre exceeds 2*rr + Ro."""
        ox = float(self.obstacle[0])
        oy = float(self.obstacle[1])
        for _ in range(MAX_PLACE_TRIES):
            x = self.rng.uniform()
            y = self.rng.uniform()
            dx = x - ox
            dy = y - oy
            if distance(dx, dy) > 2 * rr + self.r_obstacle:
                return x, y
        raise RuntimeError("could not place an object away from the obstacle")

    def random_velocity(self, speed):
        """Velocity ``((U - 0.5) * speed, (U - 0.5) * speed)``, x drawn first."""
        vx = (self.rng.uniform() - 0.5) * speed
        vy = (self.rng.uniform() - 0.5) * speed
        return vx, vy

    def spawn_food(self, j, speed):
        """(Re)spawn food item ``j``: position first, then velocity with ``speed``."""
        x, y = self.place(self.r_food)
        vx, vy = self.random_velocity(speed)
        self.food_pos[j, 0] = x
        self.food_pos[j, 1] = y
        self.food_vel[j, 0] = vx
        self.food_vel[j, 1] = vy

    def spawn_poison(self, j, speed):
        """(Re)spawn poison item ``j``: position first, then velocity with ``speed``."""
        x, y = self.place(self.r_poison)
        vx, vy = self.random_velocity(speed)
        self.poison_pos[j, 0] = x
        self.poison_pos[j, 1] = y
        self.poison_vel[j, 0] = vx
        self.poison_vel[j, 1] = vy

    # ---------------------------------------------------------------- reset

    def reset(self):
        """Place everything (RNG order: obstacle, pursuers, food, poison) and return obs."""
        # 1. Obstacle.
        if self.random_obstacle:
            ox = self.rng.uniform()
            oy = self.rng.uniform()
        else:
            ox = self.obstacle_x
            oy = self.obstacle_y
        self.obstacle[0] = ox
        self.obstacle[1] = oy

        # 2. Pursuers, at rest.
        for i in range(self.n_pursuers):
            x, y = self.place(self.r_pursuer)
            self.pursuer_pos[i, 0] = x
            self.pursuer_pos[i, 1] = y
            self.pursuer_vel[i, 0] = 0.0
            self.pursuer_vel[i, 1] = 0.0

        # 3. Food.
        for j in range(self.n_food):
            self.spawn_food(j, self.evader_speed)

        # 4. Poison: REF quirk, the initial velocity uses the food (evader) speed.
        for j in range(self.n_poison):
            self.spawn_poison(j, self.evader_speed)

        # 5. Optionally advance one step with zero actions (REF), keeping the counter at 0.
        self.step_count = 0
        if self.reset_advances_one_step:
            zeros = np.zeros((self.n_pursuers, 2), dtype=np.float64)
            obs = self.step(zeros)[0]
            self.step_count = 0
            return obs
        rows = self.observe()
        no_flags = [0.0] * self.n_pursuers
        return self.finish_obs(rows, no_flags, no_flags)

    # ---------------------------------------------------------------- sensing

    def sense_class(self, i, objects):
        """Per-ray (distance, speed) readings of pursuer ``i`` for one object class.

        ``objects`` is a list of ``(x, y, vx, vy, radius)`` in index order.  Each ray reports the
        sensed object with the smallest projection ``s`` (the first one on ties); 0, 0 if none.
        """
        px = float(self.pursuer_pos[i, 0])
        py = float(self.pursuer_pos[i, 1])
        pvx = float(self.pursuer_vel[i, 0])
        pvy = float(self.pursuer_vel[i, 1])
        dists = []
        speeds = []
        for ux, uy in self.rays:
            best_s = None
            best_speed = 0.0
            for ox, oy, ovx, ovy, orad in objects:
                dx = ox - px
                dy = oy - py
                s = ux * dx + uy * dy
                perp2 = (dx * dx + dy * dy) - s * s
                if self.ref_sensor_radius:
                    w = self.r_pursuer
                    limit = self.sensor_range
                else:
                    w = orad
                    limit = self.sensor_range + orad
                sensed = s >= 0 and s <= limit and perp2 <= w * w
                if sensed and (best_s is None or s < best_s):
                    best_s = s
                    best_speed = ux * (ovx - pvx) + uy * (ovy - pvy)
            if best_s is None:
                dists.append(0.0)
                speeds.append(0.0)
            else:
                dists.append(best_s)
                speeds.append(best_speed)
        return dists, speeds

    def observe(self):
        """Observation rows (float64 lists, flags and id not yet filled) for the current state."""
        obstacle_objs = [
            (float(self.obstacle[0]), float(self.obstacle[1]), 0.0, 0.0, self.r_obstacle)
        ]
        food_objs = []
        for j in range(self.n_food):
            food_objs.append(
                (
                    float(self.food_pos[j, 0]),
                    float(self.food_pos[j, 1]),
                    float(self.food_vel[j, 0]),
                    float(self.food_vel[j, 1]),
                    self.r_food,
                )
            )
        poison_objs = []
        for j in range(self.n_poison):
            poison_objs.append(
                (
                    float(self.poison_pos[j, 0]),
                    float(self.poison_pos[j, 1]),
                    float(self.poison_vel[j, 0]),
                    float(self.poison_vel[j, 1]),
                    self.r_poison,
                )
            )
        rows = []
        for i in range(self.n_pursuers):
            other_objs = []
            for k in range(self.n_pursuers):
                if k == i:
                    continue
                other_objs.append(
                    (
                        float(self.pursuer_pos[k, 0]),
                        float(self.pursuer_pos[k, 1]),
                        float(self.pursuer_vel[k, 0]),
                        float(self.pursuer_vel[k, 1]),
                        self.r_pursuer,
                    )
                )
            obst_d, _ = self.sense_class(i, obstacle_objs)
            food_d, food_v = self.sense_class(i, food_objs)
            pois_d, pois_v = self.sense_class(i, poison_objs)
            purs_d, purs_v = self.sense_class(i, other_objs)
            if self.speed_features:
                row = obst_d + food_d + food_v + pois_d + pois_v + purs_d + purs_v
            else:
                row = obst_d + food_d + pois_d + purs_d
            row = row + [0.0, 0.0]  # touching-food, touching-poison flags
            if self.include_id:
                row.append(float(i + 1))
            rows.append(row)
        return rows

    def finish_obs(self, rows, food_flags, poison_flags):
        """Write the two touch flags into the rows and return the float32 observation array."""
        flag_col = 7 * self.n_sensors if self.speed_features else 4 * self.n_sensors
        obs = np.zeros((self.n_pursuers, self.obs_dim), dtype=np.float32)
        for i in range(self.n_pursuers):
            rows[i][flag_col] = food_flags[i]
            rows[i][flag_col + 1] = poison_flags[i]
            for c in range(self.obs_dim):
                obs[i, c] = np.float32(rows[i][c])
        return obs

    # ---------------------------------------------------------------- step helpers

    def obstacle_collide(self, pos, vel, idx, ro_obj, factor):
        """Scale by ``factor`` the velocity of an object hitting the obstacle; maybe push it out."""
        ox = float(self.obstacle[0])
        oy = float(self.obstacle[1])
        x = float(pos[idx, 0])
        y = float(pos[idx, 1])
        dx = x - ox
        dy = y - oy
        d = distance(dx, dy)
        reach = ro_obj + self.r_obstacle
        if d <= reach:
            vel[idx, 0] = float(vel[idx, 0]) * factor
            vel[idx, 1] = float(vel[idx, 1]) * factor
            if not self.ref_obstacle_no_pushout:
                if d > 0:
                    pos[idx, 0] = ox + dx / d * reach
                    pos[idx, 1] = oy + dy / d * reach
                else:
                    pos[idx, 0] = ox + reach
                    pos[idx, 1] = oy

    def stop_at_walls(self, i):
        """Clamp pursuer ``i`` into the arena, zeroing each clamped velocity component."""
        for c in range(2):
            if self.pursuer_pos[i, c] < 0:
                self.pursuer_pos[i, c] = 0.0
                self.pursuer_vel[i, c] = 0.0
            elif self.pursuer_pos[i, c] > 1:
                self.pursuer_pos[i, c] = 1.0
                self.pursuer_vel[i, c] = 0.0

    def touches(self, i, pos, j, reach):
        """True iff pursuer ``i`` and object ``j`` (row of ``pos``) are within ``reach``."""
        dx = float(pos[j, 0]) - float(self.pursuer_pos[i, 0])
        dy = float(pos[j, 1]) - float(self.pursuer_pos[i, 1])
        return distance(dx, dy) <= reach

    def move_and_bounce(self, pos, vel, idx):
        """Drift one food/poison item by its velocity and bounce it off the arena walls."""
        x = float(pos[idx, 0]) + float(vel[idx, 0])
        y = float(pos[idx, 1]) + float(vel[idx, 1])
        vx = float(vel[idx, 0])
        vy = float(vel[idx, 1])
        if self.ref_corner_bounce:
            # REF quirk: bounce only when both coordinates are outside the arena.
            x_out = x < 0 or x > 1
            y_out = y < 0 or y > 1
            if x_out and y_out:
                vx = -vx
                vy = -vy
        else:
            if x < 0:
                x = 0.0
                vx = -vx
            elif x > 1:
                x = 1.0
                vx = -vx
            if y < 0:
                y = 0.0
                vy = -vy
            elif y > 1:
                y = 1.0
                vy = -vy
        pos[idx, 0] = x
        pos[idx, 1] = y
        vel[idx, 0] = vx
        vel[idx, 1] = vy

    # ---------------------------------------------------------------- step

    def step(self, actions):
        """Advance one step.

        Returns ``(obs, rewards, local, team, truncated, food_caught, poison_caught)``: obs float32
        (n_p, obs_dim), mixed rewards and local rewards float64 (n_p,), the team reward (float),
        the truncation flag and the numbers of food and poison items caught this step.
        """
        n_p = self.n_pursuers
        acts = np.asarray(actions, dtype=np.float64).reshape(n_p, 2)

        # 1-2. Thrust, velocity and position update, control penalty.
        control = [0.0] * n_p
        for i in range(n_p):
            ax = float(acts[i, 0])
            ay = float(acts[i, 1])
            if self.clip_actions:
                ax = min(max(ax, -1.0), 1.0)
                ay = min(max(ay, -1.0), 1.0)
            dvx = self.action_scale * ax
            dvy = self.action_scale * ay
            vx = float(self.pursuer_vel[i, 0]) + dvx
            vy = float(self.pursuer_vel[i, 1]) + dvy
            self.pursuer_vel[i, 0] = vx
            self.pursuer_vel[i, 1] = vy
            self.pursuer_pos[i, 0] = float(self.pursuer_pos[i, 0]) + vx
            self.pursuer_pos[i, 1] = float(self.pursuer_pos[i, 1]) + vy
            control[i] = self.control_penalty * (dvx * dvx + dvy * dvy)

        # 3. Walls (pursuers only): clamp each coordinate, zeroing that velocity component.
        for i in range(n_p):
            self.stop_at_walls(i)

        # 4. Obstacle: pursuers, then food, then poison.  A pursuer pushed out of the obstacle
        # through a wall is stopped at the wall again (food and poison reflect off it later).
        for i in range(n_p):
            self.obstacle_collide(self.pursuer_pos, self.pursuer_vel, i, self.r_pursuer, -0.5)
            if not self.ref_obstacle_no_pushout:
                self.stop_at_walls(i)
        for j in range(self.n_food):
            self.obstacle_collide(self.food_pos, self.food_vel, j, self.r_food, -0.5)
        for j in range(self.n_poison):
            self.obstacle_collide(self.poison_pos, self.poison_vel, j, self.r_poison, -1.0)

        # 5. Contacts and catches.
        food_reach = self.r_pursuer + self.r_food
        poison_reach = self.r_pursuer + self.r_poison
        touches_food = []
        touches_poison = []
        for i in range(n_p):
            row_f = []
            for j in range(self.n_food):
                row_f.append(self.touches(i, self.food_pos, j, food_reach))
            touches_food.append(row_f)
            row_q = []
            for j in range(self.n_poison):
                row_q.append(self.touches(i, self.poison_pos, j, poison_reach))
            touches_poison.append(row_q)
        food_caught = []
        food_encountered = []
        for j in range(self.n_food):
            count = 0
            for i in range(n_p):
                if touches_food[i][j]:
                    count += 1
            food_caught.append(count >= self.n_coop)
            food_encountered.append(count >= 1)  # 8. encounters (caught food included)
        poison_caught = []
        for j in range(self.n_poison):
            count = 0
            for i in range(n_p):
                if touches_poison[i][j]:
                    count += 1
            poison_caught.append(count >= 1)

        # 6. Sensing, with food/poison as they are now (before respawn and motion).
        rows = self.observe()

        # 7. Respawn caught food, then caught poison.
        for j in range(self.n_food):
            if food_caught[j]:
                self.spawn_food(j, self.evader_speed)
        for j in range(self.n_poison):
            if poison_caught[j]:
                self.spawn_poison(j, self.poison_speed)

        # 9. Rewards.
        n_food_caught = sum(1 for c in food_caught if c)
        n_poison_caught = sum(1 for c in poison_caught if c)
        n_encountered = sum(1 for e in food_encountered if e)
        local = np.zeros(n_p, dtype=np.float64)
        food_flags = []
        poison_flags = []
        for i in range(n_p):
            ate = 0.0
            touched = 0.0
            for j in range(self.n_food):
                if touches_food[i][j]:
                    touched = 1.0
                    if food_caught[j]:
                        ate = 1.0
            poisoned = 0.0
            touched_poison = 0.0
            for j in range(self.n_poison):
                if touches_poison[i][j]:
                    touched_poison = 1.0
                    if poison_caught[j]:
                        poisoned = 1.0
            value = control[i]
            value += self.food_reward * ate
            value += self.poison_reward * poisoned
            value += self.encounter_reward * touched
            local[i] = value
            food_flags.append(touched)
            poison_flags.append(touched_poison)
        if self.team_reward_sum:
            team = 0.0
            team += n_food_caught * self.food_reward
            team += n_poison_caught * self.poison_reward
            team += n_encountered * self.encounter_reward
            for i in range(n_p):
                team += control[i]
        else:
            total = 0.0
            for i in range(n_p):
                total += float(local[i])
            team = total / n_p
        rewards = np.zeros(n_p, dtype=np.float64)
        for i in range(n_p):
            rewards[i] = self.local_ratio * float(local[i]) + (1 - self.local_ratio) * team

        # 10. Food, then poison, drift and bounce.
        for j in range(self.n_food):
            self.move_and_bounce(self.food_pos, self.food_vel, j)
        for j in range(self.n_poison):
            self.move_and_bounce(self.poison_pos, self.poison_vel, j)

        # 11. Step counter, truncation, touch flags.
        self.step_count += 1
        truncated = self.step_count >= self.max_cycles
        obs = self.finish_obs(rows, food_flags, poison_flags)
        return obs, rewards, local, team, truncated, n_food_caught, n_poison_caught
