// waterworld_v4.hpp -- one env of Waterworld with the dynamics of PettingZoo's waterworld_v4
// (spec section 2.7), for the `dynamics = v4` configs of the Waterworld kernel (waterworld.cpp
// holds the batch, the ABI entry points and the REF world).
//
// The world lives in physics units (a 750 x 750 arena, velocities per second, one 1/15 s step
// per cycle); the state arrays of the ABI are in arena units (positions / 750, velocities / 750
// per second).  Circles bounce off the four walls (restitution 0.999) and the obstacle
// (restitution 1) through contact impulses with a position-correcting bias; every other pair
// only reports contacts.
#ifndef MADRL_WATERWORLD_V4_HPP_
#define MADRL_WATERWORLD_V4_HPP_

#include <cstdint>
#include <vector>

#include "common.hpp"

namespace madrl {

class WaterworldV4World {
 public:
  struct Outcome : StepOutcome {
    int food = 0;    // food items captured (and respawned) this step
    int poison = 0;  // poisonings (pursuer-poison contacts begun) this step
  };

  // v4-only checks of a config that passed the REF world's shared checks.
  static void ValidateConfig(const MadrlWaterworldConfig& c);
  static int ObsDim(const MadrlWaterworldConfig& c) {
    return (c.speed_features ? 8 : 5) * c.n_sensors + 2 + (c.include_id ? 1 : 0);
  }

  explicit WaterworldV4World(const MadrlWaterworldConfig& cfg);

  void Seed(uint64_t seed, uint64_t index) { rng_.Seed(seed, index); }
  void Reset(float* rows);
  // One cycle with this env's actions float32[n_pursuers, 2]; writes the observation rows.
  Outcome Step(const float* actions, float* rows);

  const double* local_rewards() const { return local_.data(); }
  double global_reward() const { return global_; }
  int episode_food() const { return ep_food_; }
  int episode_poison() const { return ep_poison_; }
  int episode_wall_bounces() const { return ep_wall_; }
  int episode_obstacle_bounces() const { return ep_obstacle_; }

  void GetState(MadrlWaterworldState* s) const;
  // Validates everything first; contacts, touch counters and correction velocities restart.
  void SetState(const MadrlWaterworldState& s, float* rows);

 private:
  struct Body {
    double x = 0.0, y = 0.0, vx = 0.0, vy = 0.0;
    double bx = 0.0, by = 0.0;  // position-correction velocity, used by the next step only
    uint8_t touching = 0;       // walls (bits 0-3) and obstacle (bit 4) touched last step
  };
  struct Contact {
    double nx, ny, depth, restitution;  // normal out of the static shape; depth < 0
  };
  static constexpr int kMaxContacts = 5;  // four walls and the obstacle
  struct Contacts {
    Contact c[kMaxContacts];
    int n = 0;
  };

  void PhysicsStep(Outcome* outcome);
  void FindStaticContacts(Body* b, double radius, Contacts* out);
  void SolveContacts(Body* b, const Contacts& contacts);
  void FoodContacts(Outcome* outcome);
  void PoisonContacts(Outcome* outcome);
  void Capture(int pursuer, int food, Outcome* outcome);
  void Observe(float* rows) const;
  void ClearContacts();
  // The nearest-object channel of one class for pursuer p (spec 2.7, waterworld_v4's argmin).
  void SenseClass(const Body& p, const Body* group, size_t count, double radius,
                  double max_speed, int skip, float* dist, float* speed) const;
  void Rewards();
  void Spawn(Body* b, double radius, double speed, bool avoid_obstacle);
  void Respawn(Body* b, double radius, double speed);
  bool ClearOfObstacle(double x, double y, double radius) const;

  const MadrlWaterworldConfig& cfg_;
  Rng rng_;
  // Physics-unit constants of the config.
  double pursuer_r_, food_r_, poison_r_, obstacle_body_r_, obstacle_sense_r_;
  double range_, max_accel_, pursuer_speed_, food_speed_, poison_speed_;
  std::vector<double> ray_x_, ray_y_;
  Body obstacle_;
  std::vector<Body> pursuers_, food_, poison_;
  std::vector<uint8_t> food_contact_, poison_contact_;  // [pursuer * n_items + item], last step
  std::vector<uint8_t> food_now_, poison_now_;          // this step's overlaps
  std::vector<int> food_counter_;                       // v4's per-food touch counter
  std::vector<int> touched_food_, poisoned_;            // per pursuer (v4's indicators)
  std::vector<uint8_t> ate_;
  std::vector<double> thrust_, local_;
  std::vector<Contacts> contacts_;                      // per body, this step (scratch)
  mutable std::vector<double> best_, best_speed_;       // per ray (sensing scratch)
  double global_ = 0.0;
  int step_ = 0;
  int ep_food_ = 0, ep_poison_ = 0, ep_wall_ = 0, ep_obstacle_ = 0;
};

}  // namespace madrl

#endif  // MADRL_WATERWORLD_V4_HPP_
