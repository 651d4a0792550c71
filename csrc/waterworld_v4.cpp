// waterworld_v4.cpp -- Waterworld with PettingZoo waterworld_v4's dynamics (spec section 2.7).
//
// One cycle: each pursuer's thrust sets its velocity; then one physics step of 1/15 s:
//   1. every body moves by (velocity + last step's correction velocity) * dt;
//   2. contacts are found at the new positions: circle against the four walls and the obstacle
//      (impulses), pursuer against food and poison (reported only: begin / separation events);
//   3. the events run (touch counters, captures and respawns) in item, then pursuer order;
//   4. each wall / obstacle contact gets a restitution impulse computed from the velocity it
//      finds (a respawned item's new one, as in the engine) and a correction velocity that
//      pushes the body out of the overlap beyond a slop, a fixed share per step.
// Observations are taken after the step.  Everything is in double, in physics units.
#include "waterworld_v4.hpp"

#include <algorithm>
#include <cmath>
#include <string>

namespace madrl {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kScale = 750.0;        // physics units per arena unit
constexpr double kDt = 1.0 / 15.0;      // one physics step per cycle
constexpr double kWallRestitution = 0.999;
constexpr double kObstacleRestitution = 1.0;
// The engine's contact defaults: overlap tolerated without correction (a float32 0.1), the
// share of the overlap left after one second (0.9^60), and solver iterations.
constexpr double kSlop = static_cast<double>(0.1f);
constexpr double kBiasLeftPerSecond = 0.0017970074436457143;
constexpr int kIterations = 10;
constexpr double kObstacleBodyRadius = 0.1;  // v4's physical obstacle, whatever obstacle_radius
constexpr int kPlaceTries = 100000;
constexpr double kMaxVelocity = 1e6;  // state check (arena units per second)
constexpr uint8_t kObstacleBit = 1u << 4;

double BiasCoefficient() { return 1.0 - std::pow(kBiasLeftPerSecond, kDt); }

}  // namespace

void WaterworldV4World::ValidateConfig(const MadrlWaterworldConfig& c) {
  Require(std::isfinite(c.pursuer_speed) && c.pursuer_speed > 0.0f && c.pursuer_speed <= 1e3f,
          "pursuer_speed must be in (0, 1000]");
  Require(c.action_scale >= 0.0f, "action_scale (pursuer_max_accel) must be >= 0");
  Require(c.evader_speed >= 0.0f && c.poison_speed >= 0.0f && c.evader_speed <= 1e3f &&
              c.poison_speed <= 1e3f,
          "evader_speed and poison_speed must be in [0, 1000] under the v4 dynamics");
  Require(!c.team_reward_sum && !c.reset_advances_one_step && !c.ref_corner_bounce &&
              !c.ref_sensor_radius && !c.ref_obstacle_no_pushout,
          "team_reward_sum, reset_advances_one_step and the ref_* flags are REF options: "
          "they must be 0 under the v4 dynamics");
}

WaterworldV4World::WaterworldV4World(const MadrlWaterworldConfig& cfg) : cfg_(cfg) {
  const double r = cfg.radius;
  pursuer_r_ = kScale * r;
  food_r_ = kScale * (2.0 * r);
  poison_r_ = kScale * (0.75 * r);
  obstacle_body_r_ =
      kScale * (cfg.v4_fixed_obstacle_body ? kObstacleBodyRadius : cfg.obstacle_radius);
  obstacle_sense_r_ = kScale * static_cast<double>(cfg.obstacle_radius);
  range_ = kScale * static_cast<double>(cfg.sensor_range);
  max_accel_ = cfg.action_scale;
  pursuer_speed_ = kScale * static_cast<double>(cfg.pursuer_speed);
  food_speed_ = kScale * static_cast<double>(cfg.evader_speed);
  poison_speed_ = kScale * static_cast<double>(cfg.poison_speed);
  const int k = cfg.n_sensors;
  const double spacing = 2.0 * kPi / k;  // rays at i * spacing, as numpy's linspace
  for (int i = 0; i < k; ++i) {
    ray_x_.push_back(std::cos(i * spacing));
    ray_y_.push_back(std::sin(i * spacing));
  }
  const int n = cfg.n_pursuers;
  pursuers_.resize(n);
  food_.resize(cfg.n_evaders);
  poison_.resize(cfg.n_poison);
  food_contact_.assign(static_cast<size_t>(n) * cfg.n_evaders, 0);
  food_now_ = food_contact_;
  poison_contact_.assign(static_cast<size_t>(n) * cfg.n_poison, 0);
  poison_now_ = poison_contact_;
  food_counter_.assign(cfg.n_evaders, 0);
  touched_food_.assign(n, 0);
  poisoned_.assign(n, 0);
  ate_.assign(n, 0);
  thrust_.assign(n, 0.0);
  local_.assign(n, 0.0);
  contacts_.resize(pursuers_.size() + food_.size() + poison_.size());
  best_.resize(k);
  best_speed_.resize(k);
}

bool WaterworldV4World::ClearOfObstacle(double x, double y, double radius) const {
  const double dx = x - obstacle_.x, dy = y - obstacle_.y;
  return std::sqrt(dx * dx + dy * dy) > 2.0 * radius + obstacle_sense_r_;
}

// A uniform position, away from the obstacle when asked (v4's respawns keep the centre farther
// than 2 * radius + obstacle_radius from the obstacle's), and a velocity uniform per component
// in [-speed, speed].
void WaterworldV4World::Spawn(Body* b, double radius, double speed, bool avoid_obstacle) {
  for (int t = 0;; ++t) {
    Require(t < kPlaceTries, "could not place an object away from the obstacle");
    b->x = rng_.Uniform() * kScale;
    b->y = rng_.Uniform() * kScale;
    if (!avoid_obstacle || ClearOfObstacle(b->x, b->y, radius)) break;
  }
  b->vx = (2.0 * rng_.Uniform() - 1.0) * speed;
  b->vy = (2.0 * rng_.Uniform() - 1.0) * speed;
}

void WaterworldV4World::Respawn(Body* b, double radius, double speed) {
  Spawn(b, radius, speed, /*avoid_obstacle=*/true);
}

void WaterworldV4World::Reset(float* rows) {
  // v4 quirk: the first spawns are drawn before the obstacle exists, so they may overlap it
  // (its first steps push them out).  Fixed: the obstacle comes first and spawns avoid it.
  const bool avoid = !cfg_.v4_spawn_in_obstacle;
  auto place_obstacle = [&] {
    obstacle_ = Body{};
    if (cfg_.random_obstacle) {
      obstacle_.x = rng_.Uniform() * kScale;
      obstacle_.y = rng_.Uniform() * kScale;
    } else {
      obstacle_.x = kScale * static_cast<double>(cfg_.obstacle_x);
      obstacle_.y = kScale * static_cast<double>(cfg_.obstacle_y);
    }
  };
  if (avoid) place_obstacle();
  for (Body& p : pursuers_) {
    Spawn(&p, pursuer_r_, 0.0, avoid);
    p.vx = p.vy = 0.0;
  }
  for (Body& f : food_) Spawn(&f, food_r_, food_speed_, avoid);
  for (Body& q : poison_) Spawn(&q, poison_r_, poison_speed_, avoid);
  if (!avoid) place_obstacle();
  for (auto* group : {&pursuers_, &food_, &poison_})
    for (Body& b : *group) b.bx = b.by = 0.0, b.touching = 0;
  ClearContacts();
  step_ = 0;
  Observe(rows);
}

// The contact indicators, capture counters and episode counts, all zero at an episode's start
// (Reset) and after SetState (which starts the episode from the given bodies).
void WaterworldV4World::ClearContacts() {
  std::fill(food_contact_.begin(), food_contact_.end(), 0);
  std::fill(poison_contact_.begin(), poison_contact_.end(), 0);
  std::fill(food_counter_.begin(), food_counter_.end(), 0);
  std::fill(touched_food_.begin(), touched_food_.end(), 0);
  std::fill(poisoned_.begin(), poisoned_.end(), 0);
  std::fill(ate_.begin(), ate_.end(), 0);
  ep_food_ = ep_poison_ = ep_wall_ = ep_obstacle_ = 0;
}

WaterworldV4World::Outcome WaterworldV4World::Step(const float* actions, float* rows) {
  for (int i = 0; i < cfg_.n_pursuers; ++i) {
    double ax = actions[2 * i], ay = actions[2 * i + 1];
    if (cfg_.clip_actions) {
      ax = std::clamp(ax, -1.0, 1.0);
      ay = std::clamp(ay, -1.0, 1.0);
    }
    ax *= max_accel_;
    ay *= max_accel_;
    const double thrust = std::sqrt(ax * ax + ay * ay);
    if (thrust > max_accel_) {  // rescaled to norm max_accel
      ax *= max_accel_ / thrust;
      ay *= max_accel_ / thrust;
    }
    Body& p = pursuers_[i];
    p.vx = std::clamp(p.vx + ax * kScale, -pursuer_speed_, pursuer_speed_);
    p.vy = std::clamp(p.vy + ay * kScale, -pursuer_speed_, pursuer_speed_);
    thrust_[i] = static_cast<double>(cfg_.control_penalty) * std::sqrt(ax * ax + ay * ay);
  }
  Outcome outcome;
  PhysicsStep(&outcome);
  Observe(rows);
  Rewards();
  ++step_;
  ep_food_ += outcome.food;
  ep_poison_ += outcome.poison;
  outcome.truncated = step_ >= cfg_.max_cycles;
  return outcome;
}

// Contacts of a circle with the walls (thick slabs whose faces are the arena's edges) and the
// obstacle, at its current position; counts those that were not there last step as bounces.
void WaterworldV4World::FindStaticContacts(Body* b, double radius, Contacts* out) {
  out->n = 0;
  uint8_t now = 0;
  const double faces[4][3] = {
      {0.0, 1.0, b->y}, {0.0, -1.0, kScale - b->y}, {1.0, 0.0, b->x}, {-1.0, 0.0, kScale - b->x}};
  for (int w = 0; w < 4; ++w) {
    const double gap = faces[w][2];  // centre to face
    if (gap < radius) {
      out->c[out->n++] = Contact{faces[w][0], faces[w][1], gap - radius, kWallRestitution};
      now |= static_cast<uint8_t>(1u << w);
    }
  }
  const double dx = b->x - obstacle_.x, dy = b->y - obstacle_.y;
  const double reach = radius + obstacle_body_r_;
  const double d2 = dx * dx + dy * dy;
  if (d2 < reach * reach) {
    const double d = std::sqrt(d2);
    // Coincident centres: any normal will do; the engine's choice is an arbitrary axis too.
    const double nx = d > 0.0 ? dx / d : 1.0, ny = d > 0.0 ? dy / d : 0.0;
    out->c[out->n++] = Contact{nx, ny, d - reach, kObstacleRestitution};
    now |= kObstacleBit;
  }
  const uint8_t begun = now & static_cast<uint8_t>(~b->touching);
  ep_wall_ += __builtin_popcount(begun & 0x0Fu);
  ep_obstacle_ += (begun & kObstacleBit) ? 1 : 0;
  b->touching = now;
}

// Sequential impulses against static shapes: the normal velocity becomes -restitution times
// the approaching one, and a separate correction velocity removes a share of the overlap.
void WaterworldV4World::SolveContacts(Body* b, const Contacts& contacts) {
  const int n = contacts.n;
  if (n == 0) return;
  static const double bias_coef = BiasCoefficient();
  double target[kMaxContacts], bounce[kMaxContacts];
  double j_bias[kMaxContacts] = {}, j_normal[kMaxContacts] = {};
  for (int c = 0; c < n; ++c) {
    const Contact& k = contacts.c[c];
    target[c] = -bias_coef * std::min(0.0, k.depth + kSlop) / kDt;
    bounce[c] = k.restitution * (b->vx * k.nx + b->vy * k.ny);
  }
  const int iterations = n == 1 ? 1 : kIterations;  // one contact converges in one pass
  for (int it = 0; it < iterations; ++it)
    for (int c = 0; c < n; ++c) {
      const Contact& k = contacts.c[c];
      const double vb = b->bx * k.nx + b->by * k.ny;
      const double jb = std::max(j_bias[c] + (target[c] - vb), 0.0);
      b->bx += k.nx * (jb - j_bias[c]);
      b->by += k.ny * (jb - j_bias[c]);
      j_bias[c] = jb;
      const double vn = b->vx * k.nx + b->vy * k.ny;
      const double jn = std::max(j_normal[c] - (bounce[c] + vn), 0.0);
      b->vx += k.nx * (jn - j_normal[c]);
      b->vy += k.ny * (jn - j_normal[c]);
      j_normal[c] = jn;
    }
}

void WaterworldV4World::PhysicsStep(Outcome* outcome) {
  for (auto* group : {&pursuers_, &food_, &poison_})
    for (Body& b : *group) {
      b.x += (b.vx + b.bx) * kDt;
      b.y += (b.vy + b.by) * kDt;
      b.bx = b.by = 0.0;
    }
  // Static contacts are found before any respawn (at the positions just reached) and solved
  // after the events, with the velocities the events leave.
  size_t slot = 0;
  for (Body& b : pursuers_) FindStaticContacts(&b, pursuer_r_, &contacts_[slot++]);
  for (Body& b : food_) FindStaticContacts(&b, food_r_, &contacts_[slot++]);
  for (Body& b : poison_) FindStaticContacts(&b, poison_r_, &contacts_[slot++]);
  FoodContacts(outcome);
  PoisonContacts(outcome);
  slot = 0;
  for (auto* group : {&pursuers_, &food_, &poison_})
    for (Body& b : *group) SolveContacts(&b, contacts_[slot++]);
}

// Pursuer-food contacts (spec 2.7): begins raise the item's counter and the pursuer's touch
// count, and pay the pursuer whose touch brings the counter to n_coop; separations lower the
// counter below n_coop, and at n_coop or more reset it, pay the separating pursuer and respawn
// the item (v4: so n_coop = 1 pays twice and later separations drive the counter negative).
// The fixed rule (v4_touch_separation_capture = 0) pays every toucher once when the counter
// reaches n_coop and respawns the item at once.
void WaterworldV4World::FoodContacts(Outcome* outcome) {
  const int n = cfg_.n_pursuers, m = cfg_.n_evaders;
  const double reach = pursuer_r_ + food_r_, reach2 = reach * reach;
  for (int j = 0; j < m; ++j) {
    const Body& f = food_[j];
    for (int i = 0; i < n; ++i) {
      const double dx = f.x - pursuers_[i].x, dy = f.y - pursuers_[i].y;
      food_now_[static_cast<size_t>(i) * m + j] = dx * dx + dy * dy < reach2;
    }
  }
  const bool v4_rule = cfg_.v4_touch_separation_capture;
  for (int j = 0; j < m; ++j) {
    for (int i = 0; i < n; ++i) {  // begins
      const size_t ij = static_cast<size_t>(i) * m + j;
      if (!food_now_[ij] || food_contact_[ij]) continue;
      ++food_counter_[j];
      ++touched_food_[i];
      if (food_counter_[j] >= cfg_.n_coop) {
        if (v4_rule) {
          ate_[i] = 1;
        } else {
          Capture(i, j, outcome);
          break;
        }
      }
    }
    for (int i = 0; i < n; ++i) {  // separations
      const size_t ij = static_cast<size_t>(i) * m + j;
      if (food_now_[ij] || !food_contact_[ij]) continue;
      if (food_counter_[j] < cfg_.n_coop) {
        --food_counter_[j];
      } else {
        food_counter_[j] = 0;
        ate_[i] = 1;
        Respawn(&food_[j], food_r_, food_speed_);
        ++outcome->food;
      }
      --touched_food_[i];
    }
  }
  food_contact_.swap(food_now_);
}

// Fixed rule: every pursuer touching food j now is paid, and every contact with it ends without
// a separation event (so the counter, which restarts at 0, never goes negative); the item
// respawns.
void WaterworldV4World::Capture(int pursuer, int j, Outcome* outcome) {
  const int m = cfg_.n_evaders;
  for (int i = 0; i < cfg_.n_pursuers; ++i) {
    const size_t ij = static_cast<size_t>(i) * m + j;
    // Counted as touching so far: every earlier contact, and this step's begins up to now.
    if (food_contact_[ij] || (food_now_[ij] && i <= pursuer)) --touched_food_[i];
    if (food_now_[ij]) ate_[i] = 1;
    food_now_[ij] = food_contact_[ij] = 0;  // no separation will follow
  }
  food_counter_[j] = 0;
  Respawn(&food_[j], food_r_, food_speed_);
  ++outcome->food;
}

// Pursuer-poison contacts: every begin poisons the pursuer and respawns the item (the engine
// still tests the other pursuers of this step against the old position).
void WaterworldV4World::PoisonContacts(Outcome* outcome) {
  const int n = cfg_.n_pursuers, m = cfg_.n_poison;
  const double reach = pursuer_r_ + poison_r_, reach2 = reach * reach;
  for (int j = 0; j < m; ++j) {
    const Body old = poison_[j];
    for (int i = 0; i < n; ++i) {
      const size_t ij = static_cast<size_t>(i) * m + j;
      const double dx = old.x - pursuers_[i].x, dy = old.y - pursuers_[i].y;
      const bool now = dx * dx + dy * dy < reach2;
      if (now && !poison_contact_[ij]) {
        ++poisoned_[i];
        ++outcome->poison;
        Respawn(&poison_[j], poison_r_, poison_speed_);
      }
      poison_contact_[ij] = now;
    }
  }
}

// Cycle rewards: local = own thrust penalty + food * ate + encounter * foods touched + poison *
// poisonings; v4 quirk: the last pursuer's thrust reaches everyone once more, in the cycle's
// share (local_ratio to it, the rest split evenly).  The team reward is the mean of the local
// ones, which reproduces v4's mixing exactly.
void WaterworldV4World::Rewards() {
  const int n = cfg_.n_pursuers;
  const double ratio = cfg_.local_ratio;
  const double last = thrust_[n - 1];
  double sum = 0.0;
  for (int i = 0; i < n; ++i) {
    double r = thrust_[i];
    if (cfg_.v4_double_last_thrust) r += last / n * (1.0 - ratio) + (i == n - 1 ? last * ratio : 0.0);
    r += static_cast<double>(cfg_.food_reward) * ate_[i];
    r += static_cast<double>(cfg_.encounter_reward) * touched_food_[i];
    r += static_cast<double>(cfg_.poison_reward) * poisoned_[i];
    local_[i] = r;
    sum += r;
    ate_[i] = 0;
    poisoned_[i] = 0;
  }
  global_ = sum / n;
}

void WaterworldV4World::Observe(float* rows) const {
  const int k = cfg_.n_sensors, dim = ObsDim(cfg_), n = cfg_.n_pursuers;
  const bool speed = cfg_.speed_features;
  for (int i = 0; i < n; ++i) {
    float* out = rows + static_cast<size_t>(i) * dim;
    const Body& p = pursuers_[i];
    // Obstacle: distance only (its reading's speed is not observed).
    SenseClass(p, &obstacle_, 1, obstacle_sense_r_, 0.0, -1, out, nullptr);
    // Barrier: the share of each ray inside the arena, 1 when it stays inside.
    float* barrier = out + k;
    for (int r = 0; r < k; ++r) {
      const double sx = ray_x_[r] * range_, sy = ray_y_[r] * range_;
      auto ratio = [](double pos, double s) {
        if (std::fabs(s) <= 1e-8) return 1.0;
        return (std::clamp(pos + s, 0.0, kScale) - pos) / s;
      };
      const double least = std::min(ratio(p.x, sx), ratio(p.y, sy));
      barrier[r] = least < 1.0 - 1e-4 ? static_cast<float>(least) + 0.0f : 1.0f;
    }
    float* slot = out + 2 * k;
    const double mine = pursuer_speed_;
    SenseClass(p, food_.data(), food_.size(), food_r_, food_speed_ + mine, -1, slot, speed ? slot + k : nullptr);
    slot += speed ? 2 * k : k;
    SenseClass(p, poison_.data(), poison_.size(), poison_r_, poison_speed_ + mine, -1, slot, speed ? slot + k : nullptr);
    slot += speed ? 2 * k : k;
    if (n > 1) {
      SenseClass(p, pursuers_.data(), pursuers_.size(), pursuer_r_, 2.0 * mine, i, slot, speed ? slot + k : nullptr);
    } else {  // v4: a lone pursuer's pursuer channels are all 0
      std::fill(slot, slot + (speed ? 2 * k : k), 0.0f);
    }
    slot += speed ? 2 * k : k;
    slot[0] = touched_food_[i] >= 1 ? 1.0f : 0.0f;
    slot[1] = poisoned_[i] >= 1 ? 1.0f : 0.0f;
    if (cfg_.include_id) slot[2] = static_cast<float>(i + 1);
  }
}

// Per ray, the object whose reading (projection / range clipped to [0, 1], 1 when unsensed) is
// smallest, the lowest index on ties, with its speed along the ray relative to the pursuer over
// `max_speed` (0 when unsensed).  Sensed: in front (projection >= 0), projection - radius within
// range, and the ray passing within the object's radius of its centre.
void WaterworldV4World::SenseClass(const Body& p, const Body* group, size_t count, double radius,
                                   double max_speed, int skip, float* dist, float* speed) const {
  const int k = cfg_.n_sensors;
  double* best = best_.data();
  double* best_v = best_speed_.data();
  for (int r = 0; r < k; ++r) best[r] = 1.0, best_v[r] = 0.0;
  const double far = (range_ + radius) * (range_ + radius) + radius * radius;
  const double r2 = radius * radius;
  bool first = true;  // the lowest index among all: the winner when every reading is 1
  for (size_t j = 0; j < count; ++j) {
    if (static_cast<int>(j) == skip) continue;
    const bool is_first = first;
    first = false;
    const Body& o = group[j];
    const double dx = o.x - p.x, dy = o.y - p.y;
    const double d2 = dx * dx + dy * dy;
    if (d2 > far * (1.0 + 1e-9)) continue;  // no ray can sense it
    const double rvx = o.vx - p.vx, rvy = o.vy - p.vy;
    for (int r = 0; r < k; ++r) {
      const double s = ray_x_[r] * dx + ray_y_[r] * dy;
      if (s < 0.0 || s - radius > range_ || d2 - s * s > r2) continue;
      const double value = std::clamp(s / range_, 0.0, 1.0);
      if (value < best[r] || (is_first && value == 1.0)) {
        best[r] = value;
        best_v[r] = max_speed > 0.0 ? (ray_x_[r] * rvx + ray_y_[r] * rvy) / max_speed : 0.0;
      }
    }
  }
  for (int r = 0; r < k; ++r) dist[r] = static_cast<float>(best[r]);
  if (speed)
    for (int r = 0; r < k; ++r) speed[r] = static_cast<float>(best_v[r]);
}

void WaterworldV4World::GetState(MadrlWaterworldState* s) const {
  s->obstacle[0] = obstacle_.x / kScale;
  s->obstacle[1] = obstacle_.y / kScale;
  auto out = [](const std::vector<Body>& g, double* pos, double* vel) {
    for (size_t j = 0; j < g.size(); ++j) {
      pos[2 * j] = g[j].x / kScale;
      pos[2 * j + 1] = g[j].y / kScale;
      vel[2 * j] = g[j].vx / kScale;
      vel[2 * j + 1] = g[j].vy / kScale;
    }
  };
  out(pursuers_, s->pursuer_pos, s->pursuer_vel);
  out(food_, s->food_pos, s->food_vel);
  out(poison_, s->poison_pos, s->poison_vel);
  s->step = step_;
}

void WaterworldV4World::SetState(const MadrlWaterworldState& s, float* rows) {
  Require(s.step >= 0 && s.step < cfg_.max_cycles, "state.step must be in [0, max_cycles)");
  auto check = [](const double* v, size_t count, bool position, const char* what) {
    for (size_t q = 0; q < count; ++q) {
      const bool ok = std::isfinite(v[q]) && (position ? (v[q] >= 0.0 && v[q] <= 1.0)
                                                       : std::fabs(v[q]) <= kMaxVelocity);
      if (!ok)
        throw Error(MADRL_ERR_ARG, std::string(what) +
                                       (position ? " must hold finite values in [0, 1]"
                                                 : " must hold finite values within +-1e6"));
    }
  };
  const size_t n = pursuers_.size(), m = food_.size(), q = poison_.size();
  check(s.obstacle, 2, true, "state.obstacle");
  check(s.pursuer_pos, 2 * n, true, "state.pursuer_pos");
  check(s.pursuer_vel, 2 * n, false, "state.pursuer_vel");
  check(s.food_pos, 2 * m, true, "state.food_pos");
  check(s.food_vel, 2 * m, false, "state.food_vel");
  check(s.poison_pos, 2 * q, true, "state.poison_pos");
  check(s.poison_vel, 2 * q, false, "state.poison_vel");
  obstacle_ = Body{};
  obstacle_.x = s.obstacle[0] * kScale;
  obstacle_.y = s.obstacle[1] * kScale;
  auto in = [](std::vector<Body>* g, const double* pos, const double* vel) {
    for (size_t j = 0; j < g->size(); ++j) {
      Body& b = (*g)[j];
      b = Body{};
      b.x = pos[2 * j] * kScale;
      b.y = pos[2 * j + 1] * kScale;
      b.vx = vel[2 * j] * kScale;
      b.vy = vel[2 * j + 1] * kScale;
    }
  };
  in(&pursuers_, s.pursuer_pos, s.pursuer_vel);
  in(&food_, s.food_pos, s.food_vel);
  in(&poison_, s.poison_pos, s.poison_vel);
  ClearContacts();
  step_ = s.step;
  Observe(rows);
}

}  // namespace madrl
