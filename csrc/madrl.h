/*
 * madrl.h -- the C ABI of madrl_fast's batched environment kernels.
 *
 * The region between the BEGIN_CDEF and END_CDEF markers is plain C that cffi parses at build
 * time (madrl_fast/_build.py); it is the single source of truth for every declaration.  Keep it
 * free of preprocessor conditionals and includes.
 *
 * Conventions
 * -----------
 * - Every entry point returns an int32_t status (MADRL_OK or an error code) and, on error, sets a
 *   thread-local message readable with madrl_last_error() until the next failing call on the same
 *   thread.  No C++ exception, abort, exit or print crosses this boundary.
 * - Every pointer an entry point reads or writes is checked: NULL gives MADRL_ERR_ARG with a
 *   message naming it (an output field as out->name).  Sizes cannot be checked; they are the
 *   caller's part of the contract.
 * - Ownership: the caller (numpy) owns every buffer.  A kernel borrows a pointer for the duration
 *   of one call and keeps none.  A handle owns only its internal simulation state.
 * - Threading: different handles may be used concurrently (cffi releases the GIL).  One handle
 *   serves one call at a time: reset, step, get_state, set_state and profile claim it for the
 *   duration of the call, and a call that finds it claimed by another thread returns
 *   MADRL_ERR_BUSY at once without touching it (dims reads only the immutable config and claims
 *   nothing; destroy waits for a call in progress to return).  `num_threads` > 1 makes a handle
 *   split its envs over its own worker threads; results are identical for every thread count
 *   because each env draws only from its own RNG, seeded from (seed, first_env + env index)
 *   (first_env lets a handle hold envs first_env... of a larger run, e.g. one Ray worker's).
 * - Failures: a step or reset checks its whole input before any env moves, so an argument
 *   error leaves every env as it was.  An error that arises while the envs move (only
 *   MADRL_ERR_ALLOC or MADRL_ERR_INTERNAL can) leaves them part-way; the handle then refuses
 *   step, get_state and set_state with MADRL_ERR_STATE until a reset succeeds.
 * - Finite outputs: every float written to a caller's buffer is finite.  Rewards and returns are
 *   computed in double and stored saturated to +-FLT_MAX; configs and states are checked so
 *   that observations cannot overflow float32.
 * - ABI version: MADRL_ABI_VERSION changes with any signature, struct or layout change; the
 *   Python loader refuses an extension built from another version.
 *
 * Row layout (A = agents per env, N = num_envs * A, row r = env * A + agent)
 * --------------------------------------------------------------------------
 *
 *   obs        float32[N, obs_dim]    row 0: env 0 agent 0   |  env e, agent a  ->  row e*A + a
 *   final_obs  float32[N, obs_dim]    row 1: env 0 agent 1   |
 *   rewards    float32[N]             ...                    |  per-env buffers are indexed by e:
 *   actions    int32[N] (discrete)    row A: env 1 agent 0   |  terminated, truncated, episode_*
 *
 * Autoreset is same-step: when env e's episode ends (termination or truncation), its rows carry
 * that step's rewards and flags, final_obs holds the episode's last observation, the episode_*
 * buffers hold its statistics, and obs already holds the first observation of the next episode.
 * final_obs and episode_* rows of envs whose episode did not end are left untouched.
 */
#ifndef MADRL_H_
#define MADRL_H_

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

// BEGIN_CDEF
#define MADRL_ABI_VERSION 6

#define MADRL_OK 0
#define MADRL_ERR_ARG 1
#define MADRL_ERR_STATE 2
#define MADRL_ERR_ALLOC 3
#define MADRL_ERR_INTERNAL 4
#define MADRL_ERR_BUSY 5 /* the handle is in use by another thread's call */

int32_t madrl_abi_version(void);
const char* madrl_last_error(void);

/* Checks that each of the `count` int64 values of `src` lies in [0, n_actions), then stores them
 * narrowed into `dst` (int32); on MADRL_ERR_ARG (a value out of range) `dst` is untouched.  The
 * discrete step path's action check in one call: int64 is what numpy and torch hand over. */
int32_t madrl_discrete_actions_from_i64(const int64_t* src, int64_t count, int32_t n_actions,
                                        int32_t* dst);

/* ---------------------------------------------------------------- Pursuit ------------------- */

/* Enumerations used by MadrlPursuitConfig (the Python config uses the names in comments). */
#define MADRL_PURSUIT_MAP_RECTANGLE 0 /* "rectangle": centre block of the spec's rectangle rule */
#define MADRL_PURSUIT_MAP_COMPLEX 1   /* "complex": the five fixed rectangles */
#define MADRL_PURSUIT_MAP_RANDOM 2    /* "random": multi-scale random map, redrawn every reset */
#define MADRL_PURSUIT_MAP_USER 3      /* "user": the obstacle array given to create() */

#define MADRL_PURSUIT_ORDER_REF 0 /* "ref": simultaneous moves, capture after evaders move */
#define MADRL_PURSUIT_ORDER_MNT 1 /* "mnt": one pursuer per sub-step, capture before evaders move */

#define MADRL_PURSUIT_OBS_VECTOR 0   /* "vector": index c*R*R + x*R + y, then the id if any */
#define MADRL_PURSUIT_OBS_IMAGE_XY 1 /* "image_xy": shape (R, R, C) indexed [x, y, c] */
#define MADRL_PURSUIT_OBS_IMAGE_YX 2 /* "image_yx": shape (R, R, C) indexed [y, x, c] */

#define MADRL_PURSUIT_SPAWN_INDEPENDENT 0  /* "independent": any free cell, overlaps allowed */
#define MADRL_PURSUIT_SPAWN_NON_ADJACENT 1 /* "non_adjacent": not on/next to the same group */

/* Copied at create(); see madrl_fast/envs/pursuit.py for the meaning of every field. */
typedef struct MadrlPursuitConfig {
  int32_t num_envs;
  int32_t num_threads;
  uint64_t seed;
  uint64_t first_env; /* global index of env 0: env e draws from (seed, first_env + e) */
  int32_t x_size;
  int32_t y_size;
  int32_t n_pursuers;
  int32_t n_evaders;
  int32_t obs_range;
  int32_t n_catch;
  int32_t max_cycles;
  int32_t map_kind;
  int32_t step_order;
  int32_t obs_layout;
  int32_t spawn_rule;
  float tag_reward;
  float catch_reward;
  float urgency_reward;
  float local_ratio;
  float constraint_window;
  float obstacle_value;
  float layer_norm;
  uint8_t surround;
  uint8_t include_id;
  uint8_t freeze_evaders;
  uint8_t external_evaders;
  uint8_t surround_border_quirk;
  uint8_t stale_out_of_map_obs;
  uint8_t truncation_overrides_termination;
} MadrlPursuitConfig;

typedef struct MadrlPursuitDims {
  int32_t num_envs;
  int32_t n_agents; /* pursuers: the controlled agents, A in the row layout */
  int32_t n_evaders;
  int32_t obs_dim;  /* floats per row, whatever the layout */
  int32_t obs_channels;
  int32_t x_size;
  int32_t y_size;
} MadrlPursuitDims;

/* Output buffers of one step, all caller-owned (see the row layout above). */
typedef struct MadrlPursuitStepOut {
  float* obs;                    /* [N, obs_dim] */
  float* final_obs;              /* [N, obs_dim] */
  float* rewards;                /* [N]  mixed: local_ratio * local + (1 - local_ratio) * mean */
  uint8_t* terminated;           /* [num_envs] all evaders caught */
  uint8_t* truncated;            /* [num_envs] max_cycles reached */
  int32_t* captures;             /* [num_envs] evaders caught this step */
  float* episode_return;         /* [N] sum of mixed rewards */
  float* episode_local_return;   /* [N] sum of local rewards */
  float* episode_global_return;  /* [num_envs] sum of the team-mean local reward */
  int32_t* episode_length;       /* [num_envs] steps */
  int32_t* episode_captures;     /* [num_envs] evaders caught in the episode */
} MadrlPursuitStepOut;

/* State of one env.  Arrays are caller-owned with the sizes given by MadrlPursuitDims:
 * obstacles[x_size * y_size] (index x * y_size + y, 1 = obstacle), pursuer_xy[n_agents * 2],
 * evader_xy[n_evaders * 2] (x, y pairs), evader_alive[n_evaders] (0 or 1).  `step` counts
 * cycles, in [0, max_cycles). */
typedef struct MadrlPursuitState {
  int8_t* obstacles;
  int32_t* pursuer_xy;
  int32_t* evader_xy;
  uint8_t* evader_alive;
  int32_t step;
} MadrlPursuitState;

typedef struct MadrlPursuit MadrlPursuit;

/* user_map: int8[x_size * y_size] (1 = obstacle), required iff map_kind is USER, else NULL. */
int32_t madrl_pursuit_create(const MadrlPursuitConfig* config, const int8_t* user_map,
                             MadrlPursuit** out);
int32_t madrl_pursuit_dims(const MadrlPursuit* env, MadrlPursuitDims* out);
/* Resets every env and writes obs.  reseed != 0 re-seeds each env's RNG from
   (seed, first_env + index). */
int32_t madrl_pursuit_reset(MadrlPursuit* env, int32_t reseed, uint64_t seed, float* obs);
/* actions: int32[N] in 0..4.  evader_actions: int32[num_envs * n_evaders] in 0..4 when the
 * config has external_evaders (entries of caught evaders are ignored), else NULL. */
int32_t madrl_pursuit_step(MadrlPursuit* env, const int32_t* actions,
                           const int32_t* evader_actions, const MadrlPursuitStepOut* out);
int32_t madrl_pursuit_get_state(const MadrlPursuit* env, int32_t env_index,
                                MadrlPursuitState* state);
/* Replaces env `env_index`'s map, positions and step counter, zeroes its episode statistics and
 * writes its rows of obs.  The whole state is checked first (0/1 flags, agents on free cells of
 * the map, step in [0, max_cycles)); a rejected state leaves the env unchanged. */
int32_t madrl_pursuit_set_state(MadrlPursuit* env, int32_t env_index,
                                const MadrlPursuitState* state, float* obs);
/* Safe on NULL; the handle is invalid afterwards. */
void madrl_pursuit_destroy(MadrlPursuit* env);

/* ------------------------------------------------------------- Waterworld ------------------- */

/* Copied at create(); see madrl_fast/envs/waterworld.py for the meaning of every field. */
typedef struct MadrlWaterworldConfig {
  int32_t num_envs;
  int32_t num_threads;
  uint64_t seed;
  uint64_t first_env; /* global index of env 0: env e draws from (seed, first_env + e) */
  int32_t n_pursuers;
  int32_t n_evaders;
  int32_t n_poison;
  int32_t n_coop;
  int32_t n_sensors;
  int32_t max_cycles;
  float sensor_range;
  float radius;
  float obstacle_radius;
  float obstacle_x;
  float obstacle_y;
  float food_reward;
  float poison_reward;
  float encounter_reward;
  float control_penalty;
  float action_scale;
  float evader_speed;
  float poison_speed;
  float local_ratio;
  uint8_t random_obstacle;
  uint8_t speed_features;
  uint8_t include_id;
  uint8_t team_reward_sum;
  uint8_t reset_advances_one_step;
  uint8_t ref_corner_bounce;
  uint8_t ref_sensor_radius;
  uint8_t ref_obstacle_no_pushout;
  uint8_t clip_actions;
  /* dynamics 1: PettingZoo waterworld_v4's physics (waterworld_v4.hpp); the fields below are
   * read only there.  Speeds are then per second and action_scale is the maximum thrust. */
  int32_t dynamics; /* 0 REF, 1 v4 */
  float pursuer_speed;
  uint8_t v4_touch_separation_capture;
  uint8_t v4_double_last_thrust;
  uint8_t v4_spawn_in_obstacle;
  uint8_t v4_fixed_obstacle_body;
} MadrlWaterworldConfig;

typedef struct MadrlWaterworldDims {
  int32_t num_envs;
  int32_t n_agents; /* pursuers */
  int32_t n_evaders;
  int32_t n_poison;
  int32_t n_sensors;
  int32_t obs_dim;
} MadrlWaterworldDims;

/* Output buffers of one step (row layout as above; actions are float32[N, 2]). */
typedef struct MadrlWaterworldStepOut {
  float* obs;                   /* [N, obs_dim] */
  float* final_obs;             /* [N, obs_dim] */
  float* rewards;               /* [N] local_ratio * local + (1 - local_ratio) * team */
  uint8_t* terminated;          /* [num_envs] always 0: the task has no terminal state */
  uint8_t* truncated;           /* [num_envs] max_cycles reached */
  int32_t* food_caught;         /* [num_envs] this step */
  int32_t* poison_caught;       /* [num_envs] this step */
  float* episode_return;        /* [N] */
  float* episode_local_return;  /* [N] */
  float* episode_global_return; /* [num_envs] sum of the team reward */
  int32_t* episode_length;      /* [num_envs] */
  int32_t* episode_food;        /* [num_envs] food items caught in the episode */
  int32_t* episode_poison;      /* [num_envs] poison items caught in the episode */
  int32_t* episode_wall_bounces;     /* [num_envs] v4: contacts begun with a wall (REF: 0) */
  int32_t* episode_obstacle_bounces; /* [num_envs] v4: contacts begun with the obstacle */
} MadrlWaterworldStepOut;

/* State of one env, caller-owned float64 arrays of (x, y) pairs in arena units (v4: velocities
 * per second; set_state there also restarts contacts and touch counters): obstacle[2],
 * pursuer_pos/vel[n_agents * 2], food_pos/vel[n_evaders * 2], poison_pos/vel[n_poison * 2]. */
typedef struct MadrlWaterworldState {
  double* obstacle;
  double* pursuer_pos;
  double* pursuer_vel;
  double* food_pos;
  double* food_vel;
  double* poison_pos;
  double* poison_vel;
  int32_t step;
} MadrlWaterworldState;

typedef struct MadrlWaterworld MadrlWaterworld;

int32_t madrl_waterworld_create(const MadrlWaterworldConfig* config, MadrlWaterworld** out);
int32_t madrl_waterworld_dims(const MadrlWaterworld* env, MadrlWaterworldDims* out);
int32_t madrl_waterworld_reset(MadrlWaterworld* env, int32_t reseed, uint64_t seed, float* obs);
/* actions: float32[N, 2], finite. */
int32_t madrl_waterworld_step(MadrlWaterworld* env, const float* actions,
                              const MadrlWaterworldStepOut* out);
int32_t madrl_waterworld_get_state(const MadrlWaterworld* env, int32_t env_index,
                                   MadrlWaterworldState* state);
/* Replaces env `env_index`'s state, zeroes its episode statistics, writes its obs rows (touch
 * flags 0).  The whole state is checked first, and a rejected one leaves the env unchanged:
 * finite values, velocities within +-1e6, obstacle and pursuers in [0, 1]^2, no pursuer centre
 * inside the obstacle (except on a wall or with ref_obstacle_no_pushout), food and poison in
 * [0, 1]^2 (unless ref_corner_bounce), room left to respawn items, step in [0, max_cycles). */
int32_t madrl_waterworld_set_state(MadrlWaterworld* env, int32_t env_index,
                                   const MadrlWaterworldState* state, float* obs);
void madrl_waterworld_destroy(MadrlWaterworld* env);

/* ----------------------------------------------------------- Multi-Walker ------------------- */

/* Copied at create(); see madrl_fast/envs/multiwalker.py for the meaning of every field. */
typedef struct MadrlMultiwalkerConfig {
  int32_t num_envs;
  int32_t num_threads;
  uint64_t seed;
  uint64_t first_env; /* global index of env 0: env e draws from (seed, first_env + e) */
  int32_t n_walkers;
  int32_t terrain_length; /* terrain points; 0 = REF's int(200 * n_walkers / 8) */
  int32_t max_cycles;
  float position_noise;
  float angle_noise;
  float forward_reward;
  float fall_reward;
  float drop_reward;
  float local_ratio;
  uint8_t terminate_on_fall;
  uint8_t remove_on_fall;
  uint8_t include_id;
  uint8_t one_hot;
  uint8_t per_walker_collision_groups;
  uint8_t failure_penalty_on_fall;
  uint8_t repeat_fall_penalty;
  uint8_t reset_advances_one_step;
  uint8_t identical_push;
  uint8_t ref_last_walker_checks;
  uint8_t ref_lidar_first_hit;
  uint8_t max_cycles_terminates;
  uint8_t profile;
} MadrlMultiwalkerConfig;

typedef struct MadrlMultiwalkerDims {
  int32_t num_envs;
  int32_t n_agents; /* walkers */
  int32_t obs_dim;
  int32_t act_dim;  /* 4: hip0, knee0, hip1, knee1 */
  int32_t n_lidar;  /* 10 */
  int32_t terrain_length; /* resolved number of terrain points */
} MadrlMultiwalkerDims;

/* Output buffers of one step (row layout as above; actions are float32[N, 4]). */
typedef struct MadrlMultiwalkerStepOut {
  float* obs;                   /* [N, obs_dim] */
  float* final_obs;             /* [N, obs_dim] */
  float* rewards;               /* [N] local_ratio * local + (1 - local_ratio) * mean(local) */
  uint8_t* terminated;          /* [num_envs] fall, drop or package at the end of the course */
  uint8_t* truncated;           /* [num_envs] max_cycles reached */
  int32_t* falls;               /* [num_envs] walkers that fell this step */
  float* episode_return;        /* [N] */
  float* episode_local_return;  /* [N] */
  float* episode_global_return; /* [num_envs] sum of the mean local reward */
  int32_t* episode_length;      /* [num_envs] */
  int32_t* episode_falls;       /* [num_envs] walkers that fell in the episode */
  int32_t* episode_dropped;     /* [num_envs] 1 if the package was dropped (or left at x < 0) */
  int32_t* episode_finished;    /* [num_envs] 1 if the package reached the end of the course */
} MadrlMultiwalkerStepOut;

/* State of one env (read-only; Box2D's contact caches cannot be restored faithfully), in
 * caller-owned float64 arrays: terrain[terrain_length * 2] (x, y) points, hulls[n_agents * 3]
 * (x, y, angle), legs[n_agents * 12] (upper0, lower0, upper1, lower1, each x, y, angle),
 * package[3] (x, y, angle), lidar[n_agents * 10] fractions of the last observation,
 * fallen[n_agents], removed[n_agents], contact[n_agents * 2] (lower-leg ground contact). */
typedef struct MadrlMultiwalkerState {
  double* terrain;
  double* hulls;
  double* legs;
  double* package;
  double* lidar;
  uint8_t* fallen;
  uint8_t* removed;
  uint8_t* contact;
  int32_t step;
  uint8_t game_over;
} MadrlMultiwalkerState;

/* Cumulative timers of a handle created with profile = 1 (seconds).  call_s: wall time inside
 * madrl_multiwalker_step; the others are summed over envs: env_s each env's whole share of the
 * step (autoresets included), physics_s b2World::Step, lidar_s the lidar ray casts, build_s the
 * world rebuilds of autoresets. */
typedef struct MadrlMultiwalkerProfile {
  double call_s;
  double env_s;
  double physics_s;
  double lidar_s;
  double build_s;
  int64_t env_steps;
} MadrlMultiwalkerProfile;

typedef struct MadrlMultiwalker MadrlMultiwalker;

int32_t madrl_multiwalker_create(const MadrlMultiwalkerConfig* config, MadrlMultiwalker** out);
int32_t madrl_multiwalker_dims(const MadrlMultiwalker* env, MadrlMultiwalkerDims* out);
int32_t madrl_multiwalker_reset(MadrlMultiwalker* env, int32_t reseed, uint64_t seed,
                                float* obs);
/* actions: float32[N, 4], finite; each value is clipped to [-1, 1]. */
int32_t madrl_multiwalker_step(MadrlMultiwalker* env, const float* actions,
                               const MadrlMultiwalkerStepOut* out);
int32_t madrl_multiwalker_get_state(const MadrlMultiwalker* env, int32_t env_index,
                                    MadrlMultiwalkerState* state);
/* Reads the timers (ERR_STATE without profile = 1); clear != 0 zeroes them afterwards. */
int32_t madrl_multiwalker_profile(MadrlMultiwalker* env, int32_t clear,
                                  MadrlMultiwalkerProfile* out);
void madrl_multiwalker_destroy(MadrlMultiwalker* env);
// END_CDEF

#ifdef __cplusplus
}
#endif

#endif  // MADRL_H_
