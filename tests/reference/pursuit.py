"""Slow, plainly written reference implementation of the Pursuit task.

This module exists only for testing.  The lockstep parity test drives it side by side with the fast
C++ kernel from the same state and with the same actions, then compares positions, observations,
rewards and episode flags.  It mirrors section 1 (Pursuit) of ``shared/spec/ENVIRONMENTS.md`` as
refined by the project's decisions (the two step orders 'ref' and 'mnt', the three observation
layouts, the surround-border and stale-observation quirks as flags).

Everything is written as plain loops over agents and cells, so that each rule can be checked by
reading it.  Speed does not matter here.  The reference never draws random numbers: the caller
supplies the actions of the pursuers and of the evaders.

Coordinates are (x, y); map arrays are indexed [x, y] and hold 1 for an obstacle cell.

Float semantics: the kernel stores float config values as float32, so each float config value is
rounded through float32 once, and all reward arithmetic is then done in float64 in the order written
below.  Observation entries are float32.
"""

import numpy as np

# Action index -> (dx, dy).
ACTION_DELTAS = ((-1, 0), (1, 0), (0, 1), (0, -1), (0, 0))
# The four orthogonal neighbour offsets (used for the tag reward and the surround capture rule).
NEIGHBOUR_DELTAS = ((-1, 0), (1, 0), (0, 1), (0, -1))

INT_KEYS = ("x_size", "y_size", "n_pursuers", "n_evaders", "obs_range", "n_catch", "max_cycles")
FLOAT_KEYS = (
    "tag_reward",
    "catch_reward",
    "urgency_reward",
    "local_ratio",
    "obstacle_value",
    "layer_norm",
)
BOOL_KEYS = (
    "surround",
    "include_id",
    "surround_border_quirk",
    "stale_out_of_map_obs",
    "truncation_overrides_termination",
)
LAYOUTS = ("vector", "image_xy", "image_yx")
STEP_ORDERS = ("ref", "mnt")


def as_float32_value(v):
    """Round a config value through float32, as the kernel stores it, and return a Python float."""
    return float(np.float32(v))


# --------------------------------------------------------------------------------------------------
# Maps
# --------------------------------------------------------------------------------------------------


def rectangle_map(x_size, y_size):
    """Rectangle map: (i, j) is an obstacle iff 0.3 < i/xs < 0.7 and 0.2 < j/ys < 0.8."""
    obstacles = np.zeros((x_size, y_size), dtype=np.int8)
    for i in range(x_size):
        for j in range(y_size):
            fx = i / x_size
            fy = j / y_size
            if 0.3 < fx < 0.7 and 0.2 < fy < 0.8:
                obstacles[i, j] = 1
    return obstacles


COMPLEX_RECTANGLES = (
    # (centre x, centre y, length x, length y), normalised.
    (0.8, 0.5, 0.1, 0.8),
    (0.4, 0.8, 0.5, 0.2),
    (0.5, 0.5, 0.4, 0.2),
    (0.3, 0.1, 0.5, 0.1),
    (0.1, 0.3, 0.1, 0.5),
)


def _rect_range(centre_frac, length_frac, scale):
    """Half-open integer index range [lo, hi) of one rectangle side, clamped into [0, scale]."""
    centre = round(scale * centre_frac)  # built-in round: half to even
    length = round(scale * length_frac)
    if length <= 1:
        lo = centre
        hi = centre + 1
    else:
        lo = centre - length // 2
        hi = centre + length // 2
    lo = min(max(lo, 0), scale)
    hi = min(max(hi, 0), scale)
    return lo, hi


def complex_map(x_size, y_size):
    """Complex map: five rectangles rasterised with the axes swapped (spec section 1.2)."""
    obstacles = np.zeros((x_size, y_size), dtype=np.int8)
    for cx, cy, lx, ly in COMPLEX_RECTANGLES:
        # (cx, lx) is scaled by y_size and gives the y range; (cy, ly) by x_size, the x range.
        y_lo, y_hi = _rect_range(cx, lx, y_size)
        x_lo, x_hi = _rect_range(cy, ly, x_size)
        for x in range(x_lo, x_hi):
            for y in range(y_lo, y_hi):
                obstacles[x, y] = 1
    return obstacles


# --------------------------------------------------------------------------------------------------
# Environment
# --------------------------------------------------------------------------------------------------


class ReferencePursuit:
    """One Pursuit environment, started from a given state.

    Attributes that tests compare after each step: ``pursuer_xy`` (n_p, 2) int64,
    ``evader_xy`` (n_e, 2) int64, ``evader_alive`` (n_e,) bool, ``step_count`` int.
    """

    def __init__(self, config, obstacles, pursuer_xy, evader_xy, evader_alive, step, prev_obs=None):
        # ---- configuration ----
        for key in INT_KEYS:
            setattr(self, key, int(config[key]))
        for key in FLOAT_KEYS:
            setattr(self, key, as_float32_value(config[key]))
        for key in BOOL_KEYS:
            setattr(self, key, bool(config[key]))
        self.step_order = str(config["step_order"])
        self.obs_layout = str(config["obs_layout"])
        if self.step_order not in STEP_ORDERS:
            raise ValueError(f"unknown step_order {self.step_order!r}")
        if self.obs_layout not in LAYOUTS:
            raise ValueError(f"unknown obs_layout {self.obs_layout!r}")
        if self.obs_range < 1 or self.obs_range % 2 != 1:
            raise ValueError("obs_range must be odd and positive")

        # ---- map ----
        obstacles = np.asarray(obstacles)
        if obstacles.shape != (self.x_size, self.y_size):
            raise ValueError("obstacles must have shape (x_size, y_size)")
        self.obstacles = np.zeros((self.x_size, self.y_size), dtype=bool)
        for x in range(self.x_size):
            for y in range(self.y_size):
                self.obstacles[x, y] = bool(obstacles[x, y])

        # ---- agents ----
        self.pursuer_xy = np.array(pursuer_xy, dtype=np.int64).reshape(self.n_pursuers, 2)
        self.evader_xy = np.array(evader_xy, dtype=np.int64).reshape(self.n_evaders, 2)
        self.evader_alive = np.array(evader_alive, dtype=bool).reshape(self.n_evaders)
        self.step_count = int(step)

        # ---- observation layout and buffer ----
        R = self.obs_range
        if self.obs_layout == "vector":
            self.n_channels = 3
            self.obs_dim = 3 * R * R + (1 if self.include_id else 0)
        else:
            self.n_channels = 3 + (1 if self.include_id else 0)
            self.obs_dim = R * R * self.n_channels
        if prev_obs is None:
            self._obs_buffer = np.zeros((self.n_pursuers, self.obs_dim), dtype=np.float32)
        else:
            prev = np.array(prev_obs, dtype=np.float32)
            if prev.shape != (self.n_pursuers, self.obs_dim):
                raise ValueError("prev_obs must have shape (n_pursuers, obs_dim)")
            self._obs_buffer = prev.copy()

    # ---------------------------------------------------------------- small grid helpers

    def in_map(self, x, y):
        return 0 <= x < self.x_size and 0 <= y < self.y_size

    def is_obstacle(self, x, y):
        """True for an in-map obstacle cell (callers check in_map first)."""
        return bool(self.obstacles[x, y])

    def moved(self, x, y, action):
        """Position after ``action`` from (x, y); stays put if the target is off-map or blocked."""
        dx, dy = ACTION_DELTAS[action]
        nx = x + dx
        ny = y + dy
        if not self.in_map(nx, ny):
            return x, y
        if self.is_obstacle(nx, ny):
            return x, y
        return nx, ny

    def pursuers_on(self, x, y):
        count = 0
        for k in range(self.n_pursuers):
            if self.pursuer_xy[k, 0] == x and self.pursuer_xy[k, 1] == y:
                count += 1
        return count

    def alive_evaders_on(self, x, y):
        count = 0
        for e in range(self.n_evaders):
            if self.evader_alive[e] and self.evader_xy[e, 0] == x and self.evader_xy[e, 1] == y:
                count += 1
        return count

    def tag_count(self, i):
        """Alive evaders on the four neighbour cells of pursuer i, each clamped into the map."""
        px = int(self.pursuer_xy[i, 0])
        py = int(self.pursuer_xy[i, 1])
        total = 0
        for dx, dy in NEIGHBOUR_DELTAS:
            cx = min(max(px + dx, 0), self.x_size - 1)
            cy = min(max(py + dy, 0), self.y_size - 1)
            total += self.alive_evaders_on(cx, cy)
        return total

    # ---------------------------------------------------------------- movement

    def move_pursuer(self, k, action):
        x, y = self.moved(int(self.pursuer_xy[k, 0]), int(self.pursuer_xy[k, 1]), action)
        self.pursuer_xy[k, 0] = x
        self.pursuer_xy[k, 1] = y

    def move_alive_evaders(self, evader_actions):
        for e in range(self.n_evaders):
            if not self.evader_alive[e]:
                continue
            action = int(evader_actions[e])
            if not 0 <= action <= 4:
                raise ValueError(f"evader action out of range: {action!r}")
            x, y = self.moved(int(self.evader_xy[e, 0]), int(self.evader_xy[e, 1]), action)
            self.evader_xy[e, 0] = x
            self.evader_xy[e, 1] = y

    # ---------------------------------------------------------------- capture

    def surround_need(self, x, y):
        """Neighbour cells that must hold a pursuer for an evader at (x, y) to be caught."""
        need = 4
        if x == 0 or x == self.x_size - 1:
            need -= 1
        if y == 0 or y == self.y_size - 1:
            need -= 1
        for dx, dy in NEIGHBOUR_DELTAS:
            nx = x + dx
            ny = y + dy
            if not self.in_map(nx, ny):
                continue
            if not self.is_obstacle(nx, ny):
                continue
            if self.surround_border_quirk and not (nx > 0 and ny > 0):
                continue  # quirk: obstacles at x == 0 or y == 0 are not discounted
            need -= 1
        return need

    def find_captures(self):
        """Test every alive evader against the current configuration.

        Returns (list of captured evader indices, bool array of capturers over pursuers).
        Nothing is removed here.
        """
        captured = []
        capturer = np.zeros(self.n_pursuers, dtype=bool)
        for e in range(self.n_evaders):
            if not self.evader_alive[e]:
                continue
            ex = int(self.evader_xy[e, 0])
            ey = int(self.evader_xy[e, 1])
            if self.surround:
                need = self.surround_need(ex, ey)
                occupied = 0
                occupied_cells = []
                for dx, dy in NEIGHBOUR_DELTAS:
                    nx = ex + dx
                    ny = ey + dy
                    if not self.in_map(nx, ny):
                        continue
                    if self.pursuers_on(nx, ny) > 0:
                        occupied += 1
                        occupied_cells.append((nx, ny))
                if occupied == need:
                    captured.append(e)
                    for k in range(self.n_pursuers):
                        if (
                            int(self.pursuer_xy[k, 0]),
                            int(self.pursuer_xy[k, 1]),
                        ) in occupied_cells:
                            capturer[k] = True
            else:
                on_cell = self.pursuers_on(ex, ey)
                if on_cell >= self.n_catch:
                    captured.append(e)
                    for k in range(self.n_pursuers):
                        if self.pursuer_xy[k, 0] == ex and self.pursuer_xy[k, 1] == ey:
                            capturer[k] = True
        return captured, capturer

    def capture_and_remove(self):
        captured, capturer = self.find_captures()
        for e in captured:
            self.evader_alive[e] = False
        return len(captured), capturer

    # ---------------------------------------------------------------- observation

    def flat_index(self, c, wx, wy):
        """Position of (channel c, window cell wx, wy) in a flattened observation row."""
        R = self.obs_range
        C = self.n_channels
        if self.obs_layout == "vector":
            return c * R * R + wx * R + wy
        if self.obs_layout == "image_xy":
            return (wx * R + wy) * C + c
        return (wy * R + wx) * C + c  # image_yx

    def observe(self):
        """Observations of all pursuers on the current configuration, float32 (n_p, obs_dim).

        Writes into the per-agent buffer (which matters only with stale_out_of_map_obs) and returns
        a copy of it.
        """
        R = self.obs_range
        h = R // 2
        obstacle_value = np.float32(self.obstacle_value)
        for i in range(self.n_pursuers):
            row = self._obs_buffer[i]
            px = int(self.pursuer_xy[i, 0])
            py = int(self.pursuer_xy[i, 1])
            id_value = np.float32(i / self.n_pursuers)
            for wx in range(R):
                for wy in range(R):
                    mx = px - h + wx
                    my = py - h + wy
                    inside = self.in_map(mx, my)
                    # channel 0: obstacles and outside-the-map padding
                    if not inside or self.is_obstacle(mx, my):
                        row[self.flat_index(0, wx, wy)] = obstacle_value
                    else:
                        row[self.flat_index(0, wx, wy)] = np.float32(0.0)
                    # channels 1 and 2: pursuer and alive-evader counts
                    if inside:
                        n_purs = self.pursuers_on(mx, my)
                        n_evad = self.alive_evaders_on(mx, my)
                        row[self.flat_index(1, wx, wy)] = np.float32(n_purs / self.layer_norm)
                        row[self.flat_index(2, wx, wy)] = np.float32(n_evad / self.layer_norm)
                    elif not self.stale_out_of_map_obs:
                        row[self.flat_index(1, wx, wy)] = np.float32(0.0)
                        row[self.flat_index(2, wx, wy)] = np.float32(0.0)
                    # else: stale quirk, channels 1 and 2 keep the buffer's old values
                    # channel 3 (image layouts only): the id at the centre cell
                    if self.obs_layout != "vector" and self.include_id:
                        if wx == h and wy == h:
                            row[self.flat_index(3, wx, wy)] = id_value
                        else:
                            row[self.flat_index(3, wx, wy)] = np.float32(0.0)
            if self.obs_layout == "vector" and self.include_id:
                row[3 * R * R] = id_value
        return self._obs_buffer.copy()

    # ---------------------------------------------------------------- step

    def step(self, actions, evader_actions):
        """One full cycle.

        Returns (obs float32 (n_p, obs_dim), rewards float64 (n_p,) after mixing,
        local rewards float64 (n_p,), terminated, truncated, captures).
        """
        n_p = self.n_pursuers
        if len(actions) != n_p:
            raise ValueError("need one action per pursuer")
        if len(evader_actions) != self.n_evaders:
            raise ValueError("need one action per evader")
        pursuer_actions = []
        for k in range(n_p):
            a = int(actions[k])
            if not 0 <= a <= 4:
                raise ValueError(f"pursuer action out of range: {a!r}")
            pursuer_actions.append(a)

        local = np.zeros(n_p, dtype=np.float64)

        if self.step_order == "ref":
            # 1. tag reward from the configuration before anybody moves
            for i in range(n_p):
                local[i] = self.tag_reward * self.tag_count(i)
            # 2. pursuers move
            for k in range(n_p):
                self.move_pursuer(k, pursuer_actions[k])
            # 3. alive evaders move
            self.move_alive_evaders(evader_actions)
            # 4. capture check on the post-move configuration
            captures, capturer = self.capture_and_remove()
        else:  # "mnt"
            # 1. sequential sub-steps: pursuer k moves, then every pursuer gets tag/n_p
            for k in range(n_p):
                self.move_pursuer(k, pursuer_actions[k])
                for i in range(n_p):
                    local[i] += self.tag_reward * self.tag_count(i) / n_p
            # 2. capture check: current pursuers, evaders where they were before this step
            captures, capturer = self.capture_and_remove()
            # 3. surviving evaders move
            self.move_alive_evaders(evader_actions)

        # catch and urgency rewards (both orders)
        for i in range(n_p):
            caught = 1.0 if capturer[i] else 0.0
            local[i] += self.catch_reward * caught + self.urgency_reward

        # mixing with the team mean (plain left-to-right sum)
        total = 0.0
        for i in range(n_p):
            total += float(local[i])
        mean = total / n_p
        rewards = np.zeros(n_p, dtype=np.float64)
        for i in range(n_p):
            rewards[i] = self.local_ratio * local[i] + (1.0 - self.local_ratio) * mean

        self.step_count += 1
        truncated = self.step_count >= self.max_cycles
        terminated = not bool(np.any(self.evader_alive))
        if self.truncation_overrides_termination and truncated:
            terminated = False  # PettingZoo: an out-of-cycles step reports truncation only
        obs = self.observe()
        return obs, rewards, local, terminated, truncated, int(captures)
