// walker_world.cpp -- WalkerWorld: one Multi-Walker env on Box2D 2.4 (spec section 3).
#include "walker_world.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>

namespace madrl {
namespace {

// Spec 3.2, in metres (pixels / kScale) unless named otherwise.
constexpr double kScale = 30.0;  // pixels per metre
constexpr float kTimeStep = 1.0f / 50.0f;
constexpr double kFps = 50.0;
constexpr int kVelocityIterations = 180;
constexpr int kPositionIterations = 60;
constexpr double kMotorTorque = 80.0;
constexpr double kHipSpeed = 4.0;   // rad/s
constexpr double kKneeSpeed = 6.0;  // rad/s
constexpr double kLidarRange = 160.0 / kScale;
constexpr double kPushForce = 5.0;  // initial horizontal push, U(-5, 5)
constexpr double kLegDown = -8.0 / kScale;
constexpr double kLegW = 8.0 / kScale;
constexpr double kLegH = 34.0 / kScale;
constexpr double kViewportW = 600.0, kViewportH = 400.0;  // pixels
constexpr double kTerrainStep = 14.0 / kScale;
constexpr double kTerrainHeight = kViewportH / kScale / 4.0;
constexpr int kTerrainGrass = 10;     // steps; also the end margin of the course
constexpr int kTerrainStartPad = 20;  // flat steps at the start
constexpr double kTerrainFriction = 2.5;
constexpr int kWalkerSeparation = 10;  // terrain steps between walkers
constexpr double kPackageHalfW = 120.0 / kScale;  // times n / 1.75
constexpr double kPackageHalfH = 5.0 / kScale;
constexpr double kPi = 3.14159265358979323846;

// Collision categories of the REF filtering (spec 3.4); MNT uses the default 0x1 plus groups.
constexpr uint16_t kTerrainBits = 0x1;
constexpr uint16_t kWalkerBits = 0x2;
constexpr uint16_t kLowerLegBits = 0x20;
constexpr uint16_t kPackageBits = 0x4;

// Body tags in b2BodyUserData::pointer: kind in the low 3 bits, then walker * 2 + leg.
enum Kind : uintptr_t { kNone = 0, kTerrain = 1, kPackage = 2, kHull = 3, kUpper = 4, kLower = 5 };
struct Tag {
  uintptr_t kind;
  int walker, leg;
};
uintptr_t MakeTag(Kind kind, int walker = 0, int leg = 0) {
  return kind | (static_cast<uintptr_t>(walker * 2 + leg) << 3);
}
Tag ReadTag(b2Body* body) {
  const uintptr_t p = body->GetUserData().pointer;
  const int slot = static_cast<int>(p >> 3);
  return Tag{p & 7u, slot / 2, slot % 2};
}

int64_t NowNs() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(
             std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

// Adds the time between construction and destruction to `*sink` when `on`.
class ScopedTimer {
 public:
  ScopedTimer(bool on, int64_t* sink) : sink_(on ? sink : nullptr), t0_(on ? NowNs() : 0) {}
  ~ScopedTimer() {
    if (sink_) *sink_ += NowNs() - t0_;
  }

 private:
  int64_t* sink_;
  int64_t t0_;
};

// One lidar ray: fixtures without category bit 0x1 are ignored; the nearest hit is kept, or
// (REF) the first one Box2D reports.
class LidarRay : public b2RayCastCallback {
 public:
  explicit LidarRay(bool first_hit) : first_hit_(first_hit) {}
  float ReportFixture(b2Fixture* fixture, const b2Vec2&, const b2Vec2&, float fraction) override {
    if ((fixture->GetFilterData().categoryBits & kTerrainBits) == 0) return -1.0f;  // skip it
    fraction_ = std::min(fraction_, fraction);
    return first_hit_ ? 0.0f : fraction;  // 0 ends the cast; `fraction` clips it
  }
  float fraction_ = 1.0f;

 private:
  bool first_hit_;
};

}  // namespace

int WalkerObsDim(const MadrlMultiwalkerConfig& c) {
  return kWalkerBaseObs + 7 + (c.include_id ? (c.one_hot ? kWalkerOneHot : 1) : 0);
}

int WalkerTerrainLength(const MadrlMultiwalkerConfig& c) {
  return c.terrain_length > 0 ? c.terrain_length : 200 * c.n_walkers / 8;
}

class WalkerWorld::Listener : public b2ContactListener {
 public:
  explicit Listener(WalkerWorld* owner) : owner_(owner) {}
  void BeginContact(b2Contact* c) override {
    owner_->OnContact(c->GetFixtureA()->GetBody(), c->GetFixtureB()->GetBody(), true);
  }
  void EndContact(b2Contact* c) override {
    owner_->OnContact(c->GetFixtureA()->GetBody(), c->GetFixtureB()->GetBody(), false);
  }

 private:
  WalkerWorld* owner_;
};

WalkerWorld::WalkerWorld(const MadrlMultiwalkerConfig& cfg)
    : cfg_(cfg),
      n_(cfg.n_walkers),
      terrain_length_(WalkerTerrainLength(cfg)),
      obs_dim_(WalkerObsDim(cfg)),
      package_length_(240.0 / kScale * cfg.n_walkers / 1.75),
      listener_(std::make_unique<Listener>(this)),
      walkers_(cfg.n_walkers),
      terrain_x_(terrain_length_),
      terrain_y_(terrain_length_),
      local_(cfg.n_walkers) {
  for (int j = 0; j < kWalkerLidar; ++j) {
    const double a = 1.5 * j / kWalkerLidar;  // ray 0 straight down, then tilted forward
    ray_offsets_[j] = b2Vec2(static_cast<float>(std::sin(a) * kLidarRange),
                             static_cast<float>(-std::cos(a) * kLidarRange));
  }
}

WalkerWorld::~WalkerWorld() = default;

void WalkerWorld::Seed(uint64_t seed, uint64_t index) {
  rng_.Seed(seed, index);
  push_seed_ = seed;
  push_index_ = index;
  have_spare_normal_ = false;
}

// ------------------------------------------------------------------------------ building ---

void WalkerWorld::Build() {
  ScopedTimer timer(profiling(), &timers_.build_ns);
  world_.reset();  // the old world and every body in it
  world_ = std::make_unique<b2World>(b2Vec2(0.0f, -10.0f));
  world_->SetContactListener(listener_.get());
  game_over_ = false;
  BuildTerrain();
  BuildPackage();
  Rng identical;  // MNT quirk: one push for every walker, the same at every reset
  identical.Seed(push_seed_ ^ 0x5DEECE66DULL, push_index_);
  const double shared_push = identical.Uniform(-kPushForce, kPushForce);
  const double y = kTerrainHeight + 2.0 * kLegH;
  for (int i = 0; i < n_; ++i) {
    const double x = kTerrainStep * kTerrainStartPad / 2 + kWalkerSeparation * i * kTerrainStep;
    const double push = cfg_.identical_push ? shared_push : rng_.Uniform(-kPushForce, kPushForce);
    walkers_[i] = Walker{};
    BuildWalker(i, x, y, push);
  }
  package_shaping_ = cfg_.forward_reward * 130.0 * package_->GetPosition().x / kScale;
}

// Spec 3.9: a smoothed random walk around kTerrainHeight, flat for the start pad, with a flat
// "one-shot" step whenever the run counter expires; one static body of two-sided edges.
void WalkerWorld::BuildTerrain() {
  double y = kTerrainHeight, velocity = 0.0;
  int counter = kTerrainStartPad;
  bool one_shot = false;
  for (int k = 0; k < terrain_length_; ++k) {
    if (!one_shot) {
      const double toward = kTerrainHeight - y;
      velocity = 0.8 * velocity + 0.01 * ((toward > 0) - (toward < 0));
      if (k > kTerrainStartPad) velocity += rng_.Uniform(-1.0, 1.0) / kScale;
      y += velocity;
    }
    one_shot = false;
    terrain_x_[k] = k * kTerrainStep;
    terrain_y_[k] = y;
    if (--counter == 0) {
      counter = kTerrainGrass / 2 + static_cast<int>(rng_.Below(kTerrainGrass / 2));  // 5..9
      one_shot = true;
    }
  }
  b2BodyDef def;  // static
  def.userData.pointer = MakeTag(kTerrain);
  terrain_ = world_->CreateBody(&def);
  b2EdgeShape edge;
  b2FixtureDef fd;
  fd.shape = &edge;
  fd.friction = static_cast<float>(kTerrainFriction);
  fd.filter.categoryBits = kTerrainBits;
  for (int k = 0; k + 1 < terrain_length_; ++k) {
    edge.SetTwoSided(b2Vec2(static_cast<float>(terrain_x_[k]), static_cast<float>(terrain_y_[k])),
                     b2Vec2(static_cast<float>(terrain_x_[k + 1]),
                            static_cast<float>(terrain_y_[k + 1])));
    terrain_->CreateFixture(&fd);
  }
}

void WalkerWorld::BuildPackage() {
  const double scale = n_ / 1.75;
  double x = 0.0;
  for (int i = 0; i < n_; ++i)
    x += kTerrainStep * kTerrainStartPad / 2 + kWalkerSeparation * i * kTerrainStep;
  b2BodyDef def;
  def.type = b2_dynamicBody;
  def.position.Set(static_cast<float>(x / n_), static_cast<float>(kTerrainHeight + 3 * kLegH));
  def.userData.pointer = MakeTag(kPackage);
  package_ = world_->CreateBody(&def);
  b2PolygonShape box;
  box.SetAsBox(static_cast<float>(kPackageHalfW * scale), static_cast<float>(kPackageHalfH));
  b2FixtureDef fd;
  fd.shape = &box;
  fd.density = 1.0f;
  fd.friction = 0.5f;
  fd.restitution = 0.0f;
  fd.filter.categoryBits = kPackageBits;  // never seen by the lidar; legs' masks exclude it
  fd.filter.maskBits = 0xFFFF;
  package_->CreateFixture(&fd);
}

b2Filter WalkerWorld::PartFilter(int i, bool lower) const {
  b2Filter f;
  if (cfg_.per_walker_collision_groups) {  // MNT: default bits, never with its own parts
    f.groupIndex = static_cast<int16_t>(-(i + 1));
  } else {  // REF: legs collide with the ground only
    f.categoryBits = lower ? kLowerLegBits : kWalkerBits;
    f.maskBits = kTerrainBits;
  }
  return f;
}

b2Body* WalkerWorld::LegPart(int i, int part, double x, double y, double angle, double half_w) {
  b2BodyDef def;
  def.type = b2_dynamicBody;
  def.position.Set(static_cast<float>(x), static_cast<float>(y));
  def.angle = static_cast<float>(angle);
  const bool lower = part % 2 == 1;
  def.userData.pointer = MakeTag(lower ? kLower : kUpper, i, part / 2);
  b2Body* body = world_->CreateBody(&def);
  b2PolygonShape box;
  box.SetAsBox(static_cast<float>(half_w), static_cast<float>(kLegH / 2));
  b2FixtureDef fd;
  fd.shape = &box;
  fd.density = 1.0f;
  fd.restitution = 0.0f;
  fd.filter = PartFilter(i, lower);
  body->CreateFixture(&fd);
  return body;
}

void WalkerWorld::BuildWalker(int i, double x, double y, double push) {
  Walker& w = walkers_[i];
  b2BodyDef def;
  def.type = b2_dynamicBody;
  def.position.Set(static_cast<float>(x), static_cast<float>(y));
  def.userData.pointer = MakeTag(kHull, i);
  w.hull = world_->CreateBody(&def);
  const double px[5][2] = {{-30, 9}, {6, 9}, {34, 1}, {34, -8}, {-30, -8}};
  b2Vec2 points[5];
  for (int k = 0; k < 5; ++k)
    points[k].Set(static_cast<float>(px[k][0] / kScale), static_cast<float>(px[k][1] / kScale));
  b2PolygonShape hull;
  hull.Set(points, 5);
  b2FixtureDef fd;
  fd.shape = &hull;
  fd.density = 5.0f;
  fd.friction = 0.1f;
  fd.restitution = 0.0f;
  fd.filter = PartFilter(i, false);
  if (!cfg_.per_walker_collision_groups) fd.filter.maskBits = 0xFFFF;  // REF: hulls hit all
  w.hull->CreateFixture(&fd);
  w.hull->ApplyForceToCenter(b2Vec2(static_cast<float>(push), 0.0f), true);
  for (int leg = 0; leg < 2; ++leg) {
    const double tilt = leg == 0 ? -0.05 : 0.05;
    b2Body* upper = LegPart(i, 2 * leg, x, y - kLegH / 2 - kLegDown, tilt, kLegW / 2);
    b2Body* lower = LegPart(i, 2 * leg + 1, x, y - 1.5 * kLegH - kLegDown, tilt, 0.4 * kLegW);
    b2RevoluteJointDef hip;
    hip.bodyA = w.hull;
    hip.bodyB = upper;
    hip.localAnchorA.Set(0.0f, static_cast<float>(kLegDown));
    hip.localAnchorB.Set(0.0f, static_cast<float>(kLegH / 2));
    hip.enableMotor = hip.enableLimit = true;
    hip.maxMotorTorque = static_cast<float>(kMotorTorque);
    // REF's joint definition (pybox2d, given both bodies) records their angle difference as
    // the reference angle: the hip angle, its limits and observation 4 / 9 count from the
    // as-built tilt (0 at reset).  The knee's two segments share the tilt, so its reference is 0.
    hip.referenceAngle = static_cast<float>(tilt);
    hip.lowerAngle = -0.8f;
    hip.upperAngle = 1.1f;
    b2RevoluteJointDef knee;
    knee.bodyA = upper;
    knee.bodyB = lower;
    knee.localAnchorA.Set(0.0f, static_cast<float>(-kLegH / 2));
    knee.localAnchorB.Set(0.0f, static_cast<float>(kLegH / 2));
    knee.enableMotor = knee.enableLimit = true;
    knee.maxMotorTorque = static_cast<float>(kMotorTorque);
    knee.lowerAngle = -1.6f;
    knee.upperAngle = -0.1f;
    w.parts[2 * leg] = upper;
    w.parts[2 * leg + 1] = lower;
    w.joints[2 * leg] = static_cast<b2RevoluteJoint*>(world_->CreateJoint(&hip));
    w.joints[2 * leg + 1] = static_cast<b2RevoluteJoint*>(world_->CreateJoint(&knee));
  }
}

void WalkerWorld::RemoveWalker(Walker* w) {
  world_->DestroyBody(w->hull);  // also destroys the hip joints and the hull's contacts
  for (b2Body* part : w->parts) world_->DestroyBody(part);
  w->hull = nullptr;
  w->parts.fill(nullptr);
  w->joints.fill(nullptr);
  w->contact.fill(false);
  w->lidar.fill(0.0f);
  w->removed = true;
}

// ----------------------------------------------------------------------------- contacts ---

// Spec 3.4: a hull touching anything but the package has fallen; the package touching anything
// but a hull is dropped; a lower leg's contact flag follows its contacts.
void WalkerWorld::OnContact(b2Body* a, b2Body* b, bool begin) {
  const Tag ta = ReadTag(a), tb = ReadTag(b);
  if (begin) {
    if ((ta.kind == kPackage && tb.kind != kHull) || (tb.kind == kPackage && ta.kind != kHull))
      game_over_ = true;
    if (ta.kind == kHull && tb.kind != kPackage) walkers_[ta.walker].fallen = true;
    if (tb.kind == kHull && ta.kind != kPackage) walkers_[tb.walker].fallen = true;
  }
  if (ta.kind == kLower) walkers_[ta.walker].contact[ta.leg] = begin;
  if (tb.kind == kLower) walkers_[tb.walker].contact[tb.leg] = begin;
}

// -------------------------------------------------------------------------------- steps ---

void WalkerWorld::Reset(float* rows) {
  Build();
  if (cfg_.reset_advances_one_step) {  // REF: one zero-action step before the first obs
    ApplyActions(nullptr);
    PhysicsStep();
    for (Walker& w : walkers_) w.angle_shaping = -5.0 * std::fabs(w.hull->GetAngle());
    package_shaping_ = cfg_.forward_reward * 130.0 * package_->GetPosition().x / kScale;
  }
  Observe(rows);
  step_ = 0;
  ep_falls_ = ep_dropped_ = ep_finished_ = 0;
}

WalkerOutcome WalkerWorld::Step(const Inputs& in, int env, float* rows) {
  ApplyActions(in.actions + static_cast<size_t>(env) * n_ * kWalkerActDim);
  PhysicsStep();
  Observe(rows);
  WalkerOutcome out = Rewards();
  ++step_;
  if (step_ >= cfg_.max_cycles) {
    if (cfg_.max_cycles_terminates)
      out.terminated = true;  // MNT quirk: the time limit reported as termination
    else
      out.truncated = !out.terminated;
  }
  return out;
}

// Spec 3.7: per joint, motor speed sign(a) * (4 or 6) rad/s and torque 80 * min(|a|, 1).
// nullptr means all zero (REF's reset step).
void WalkerWorld::ApplyActions(const float* actions) {
  for (int i = 0; i < n_; ++i) {
    Walker& w = walkers_[i];
    if (w.removed) continue;
    for (int j = 0; j < kWalkerActDim; ++j) {
      const double a = actions ? std::clamp(static_cast<double>(actions[4 * i + j]), -1.0, 1.0)
                               : 0.0;
      const double speed = j % 2 == 0 ? kHipSpeed : kKneeSpeed;
      w.joints[j]->SetMotorSpeed(static_cast<float>(speed * ((a > 0) - (a < 0))));
      w.joints[j]->SetMaxMotorTorque(static_cast<float>(kMotorTorque * std::fabs(a)));
    }
  }
}

void WalkerWorld::PhysicsStep() {
  ScopedTimer timer(profiling(), &timers_.physics_ns);
  world_->Step(kTimeStep, kVelocityIterations, kPositionIterations);
}

void WalkerWorld::Lidar(Walker* w) {
  const b2Vec2 origin = w->hull->GetPosition();
  for (int j = 0; j < kWalkerLidar; ++j) {
    LidarRay ray(cfg_.ref_lidar_first_hit != 0);
    world_->RayCast(&ray, origin, origin + ray_offsets_[j]);
    w->lidar[j] = ray.fraction_;
  }
}

double WalkerWorld::Normal(double stddev) {
  if (stddev == 0.0) return 0.0;
  if (have_spare_normal_) {
    have_spare_normal_ = false;
    return stddev * spare_normal_;
  }
  const double u1 = 1.0 - rng_.Uniform();  // (0, 1]
  const double u2 = rng_.Uniform();
  const double r = std::sqrt(-2.0 * std::log(u1));
  spare_normal_ = r * std::sin(2.0 * kPi * u2);
  have_spare_normal_ = true;
  return stddev * r * std::cos(2.0 * kPi * u2);
}

void WalkerWorld::Observe(float* rows) {
  {
    ScopedTimer timer(profiling(), &timers_.lidar_ns);
    for (Walker& w : walkers_)
      if (!w.removed) Lidar(&w);
  }
  for (int i = 0; i < n_; ++i) WriteRow(i, rows + static_cast<size_t>(i) * obs_dim_);
}

// Spec 3.6: 24 base values, neighbours, package, then the id.
void WalkerWorld::WriteRow(int i, float* row) {
  std::memset(row, 0, sizeof(float) * obs_dim_);
  const Walker& w = walkers_[i];
  if (cfg_.include_id) {
    if (cfg_.one_hot)
      row[kWalkerBaseObs + 7 + i] = 1.0f;
    else
      row[kWalkerBaseObs + 7] = static_cast<float>(static_cast<double>(i) / n_);
  }
  if (w.removed) return;  // MNT: a removed walker observes zeros
  const b2Vec2 pos = w.hull->GetPosition();
  const b2Vec2 vel = w.hull->GetLinearVelocity();
  row[0] = w.hull->GetAngle();
  row[1] = static_cast<float>(2.0 * w.hull->GetAngularVelocity() / kFps);
  row[2] = static_cast<float>(0.3 * vel.x * (kViewportW / kScale) / kFps);
  row[3] = static_cast<float>(0.3 * vel.y * (kViewportH / kScale) / kFps);
  for (int leg = 0; leg < 2; ++leg) {
    const b2RevoluteJoint* hip = w.joints[2 * leg];
    const b2RevoluteJoint* knee = w.joints[2 * leg + 1];
    float* out = row + 4 + 5 * leg;
    out[0] = hip->GetJointAngle();
    out[1] = static_cast<float>(hip->GetJointSpeed() / kHipSpeed);
    out[2] = knee->GetJointAngle() + 1.0f;
    out[3] = static_cast<float>(knee->GetJointSpeed() / kKneeSpeed);
    out[4] = w.contact[leg] ? 1.0f : 0.0f;
  }
  std::copy(w.lidar.begin(), w.lidar.end(), row + 14);
  float* rel = row + kWalkerBaseObs;
  for (int side = 0; side < 2; ++side) {  // left neighbour, then right
    const int j = side == 0 ? i - 1 : i + 1;
    if (j < 0 || j >= n_ || walkers_[j].removed) continue;
    const b2Vec2 other = walkers_[j].hull->GetPosition();
    rel[2 * side] =
        static_cast<float>((other.x - pos.x) / package_length_ + Normal(cfg_.position_noise));
    rel[2 * side + 1] =
        static_cast<float>((other.y - pos.y) / package_length_ + Normal(cfg_.position_noise));
  }
  const b2Vec2 p = package_->GetPosition();
  rel[4] = static_cast<float>((p.x - pos.x) / package_length_ + Normal(cfg_.position_noise));
  rel[5] = static_cast<float>((p.y - pos.y) / package_length_ + Normal(cfg_.position_noise));
  rel[6] = static_cast<float>(package_->GetAngle() + Normal(cfg_.angle_noise));
}

double WalkerWorld::CheckX() const {
  const Walker& last = walkers_[n_ - 1];
  if (cfg_.ref_last_walker_checks && !last.removed) return last.hull->GetPosition().x;
  return package_->GetPosition().x;
}

// Spec 3.7: shaping rewards, fall and drop penalties, termination (both presets' rules).
WalkerOutcome WalkerWorld::Rewards() {
  WalkerOutcome out;
  const double shaping = cfg_.forward_reward * 130.0 * package_->GetPosition().x / kScale;
  const double progress = shaping - package_shaping_;
  package_shaping_ = shaping;
  bool any_fallen = false;
  for (int i = 0; i < n_; ++i) {
    Walker& w = walkers_[i];
    double r = progress;
    if (!w.removed) {
      const double s = -5.0 * std::fabs(w.hull->GetAngle());
      r += s - w.angle_shaping;
      w.angle_shaping = s;
    }
    if (w.fallen) {
      any_fallen = true;
      if (!w.fall_paid) ++out.falls;
      if (cfg_.repeat_fall_penalty || !w.fall_paid) {
        r += cfg_.fall_reward;
        if (cfg_.failure_penalty_on_fall && !cfg_.terminate_on_fall) r += cfg_.drop_reward;
      }
      w.fall_paid = true;
      if (cfg_.remove_on_fall && !w.removed) RemoveWalker(&w);
    }
    local_[i] = r;
  }
  const double x = CheckX();
  const bool dropped = game_over_ || x < 0.0;
  const bool fall_ends = cfg_.terminate_on_fall && any_fallen;
  if (dropped || (cfg_.failure_penalty_on_fall && fall_ends))
    for (double& r : local_) r += cfg_.drop_reward;
  const bool finished = !dropped && x > (terrain_length_ - kTerrainGrass) * kTerrainStep;
  out.terminated = dropped || fall_ends || finished;
  double sum = 0.0;
  for (double r : local_) sum += r;
  global_ = sum / n_;
  ep_falls_ += out.falls;
  ep_dropped_ = ep_dropped_ || dropped;
  ep_finished_ = ep_finished_ || finished;
  return out;
}

// ------------------------------------------------------------------------------ outputs ---

void WalkerWorld::WriteStep(int env, const WalkerOutcome& outcome,
                            const MadrlMultiwalkerStepOut& out) const {
  out.falls[env] = outcome.falls;
}

void WalkerWorld::WriteEpisode(int env, const MadrlMultiwalkerStepOut& out) const {
  out.episode_falls[env] = ep_falls_;
  out.episode_dropped[env] = ep_dropped_;
  out.episode_finished[env] = ep_finished_;
}

void WalkerWorld::BeginEnvStep() {
  if (profiling()) env_step_t0_ = NowNs();
}

void WalkerWorld::EndEnvStep() {
  if (!profiling()) return;
  timers_.env_ns += NowNs() - env_step_t0_;
  ++timers_.steps;
}

void WalkerWorld::GetState(MadrlMultiwalkerState* s) const {
  for (int k = 0; k < terrain_length_; ++k) {
    s->terrain[2 * k] = terrain_x_[k];
    s->terrain[2 * k + 1] = terrain_y_[k];
  }
  auto pose = [](const b2Body* body, double* out) {
    out[0] = body ? body->GetPosition().x : 0.0;
    out[1] = body ? body->GetPosition().y : 0.0;
    out[2] = body ? body->GetAngle() : 0.0;
  };
  for (int i = 0; i < n_; ++i) {
    const Walker& w = walkers_[i];
    pose(w.hull, s->hulls + 3 * i);
    for (int p = 0; p < 4; ++p) pose(w.parts[p], s->legs + 12 * i + 3 * p);
    for (int j = 0; j < kWalkerLidar; ++j) s->lidar[kWalkerLidar * i + j] = w.lidar[j];
    s->fallen[i] = w.fallen;
    s->removed[i] = w.removed;
    s->contact[2 * i] = w.contact[0];
    s->contact[2 * i + 1] = w.contact[1];
  }
  pose(package_, s->package);
  s->step = step_;
  s->game_over = game_over_;
}

}  // namespace madrl
