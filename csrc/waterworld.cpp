// waterworld.cpp -- batched Waterworld kernel (spec section 2, the REF dynamics of the paper;
// configs with dynamics = 1 get waterworld_v4's instead, waterworld_v4.hpp, through
// WaterworldAnyWorld at the bottom).
//
// WaterworldWorld is one env: the obstacle, pursuers, food and poison with positions and velocities
// in the unit square, its RNG and its episode's catch counts; the batch machinery is
// Batch<WaterworldWorld> (common.hpp), which the entry points at the bottom wrap.  Each class of
// objects is bucketed into a uniform grid of wide columns and fine rows, with its positions copied
// in bucket order; sensing walks only the cells that meet the square around the sensing disc, and
// tests each object in reach only against the rays whose angle it can cover (the two rays around
// its bearing when it is far enough away), so the cost grows with the objects actually in range.
// The ray tests run two rays at a time and without data-dependent branches where SSE2 exists (a
// plain scalar version otherwise).  All arithmetic is in double, in a fixed order (and without FMA
// contraction), so the kernel matches the plain-Python reference bit for bit.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <memory>
#include <optional>
#include <string>
#include <vector>
#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include "common.hpp"
#include "waterworld_v4.hpp"

namespace madrl {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr int kPlaceTries = 100000;  // rejection-sampling budget of a spawn away from the obstacle
constexpr double kAngleSlack = 0.01;  // radians added to each side of a candidate ray interval
constexpr double kVanishingD2 = 1e-200;  // squared distances below this test every ray
constexpr int kFarLead = 3;  // far candidates whose bracketing rays are found ahead of the tests
// Grid shape, in cells per sensing reach: a few wide columns (each column of the walked square is
// a loop whose unpredictable length costs a branch miss) and rows fine enough that the square's
// rows fit the disc closely.  Neither axis has more than about one cell per object (per column
// count) and twice that in rows, which would only add bucket overhead per step.
constexpr double kColumnsPerReach = 1.5;
constexpr double kRowsPerReach = 8.0;

struct Vec2 {
  double x = 0.0, y = 0.0;
};

// Bounds that keep every observation a finite float32: velocities (arena units per step) and
// the speed scales they are drawn from.
constexpr double kMaxVelocity = 1e6;
constexpr double kMaxSpeed = 1e6;
// Place draws up to kPlaceTries uniform points; with at least this share of the arena free of
// the obstacle's clearance, all of them miss with probability below (1 - 1e-3)^1e5 < e^-100.
constexpr double kMinFreeShare = 1e-3;

// Share of the unit square farther than `clearance` from `centre` (midpoint rule over x; the
// error is far below kMinFreeShare).
double FreeShare(const Vec2& centre, double clearance) {
  constexpr int kSlices = 4096;
  double covered = 0.0;
  for (int k = 0; k < kSlices; ++k) {
    const double dx = (k + 0.5) / kSlices - centre.x;
    if (std::fabs(dx) >= clearance) continue;
    const double h = std::sqrt(clearance * clearance - dx * dx);
    covered += std::clamp(centre.y + h, 0.0, 1.0) - std::clamp(centre.y - h, 0.0, 1.0);
  }
  return 1.0 - covered / kSlices;
}

// The distance Place keeps between an object's centre and the obstacle's, for the largest
// object class present (food 2r, pursuers r, poison 0.75r).
double PlaceClearance(const MadrlWaterworldConfig& c) {
  const double r = c.radius;
  const double largest = c.n_evaders > 0 ? 2.0 * r : r;
  return 2.0 * largest + c.obstacle_radius;
}

bool InArena(double x, double y) { return 0.0 <= x && x <= 1.0 && 0.0 <= y && y <= 1.0; }

// Objects of one class (food, poison or pursuers) and their grid buckets.
struct Group {
  double radius = 0.0;
  std::vector<Vec2> pos, vel;
  std::vector<int> cell_start;  // bucket c holds items [cell_start[c], cell_start[c + 1])
  std::vector<int> items;       // item indices sorted by cell
  std::vector<double> sx, sy, svx, svy;  // positions and velocities in the same (bucket) order,
                                         // with one padding slot for two-at-a-time reads
  std::vector<int> slot_of;     // each item's bucket slot
  std::vector<int> cell_of;     // scratch: each item's cell
  std::vector<int> cursor;      // scratch: next free slot per bucket
};

// Upper bound of the half-angle under which a disc of radius w is seen from squared distance
// d2 > w^2: asin(w/d) <= tan(asin(w/d)) = w / sqrt(d2 - w^2), capped at a right angle.
double HalfAngleBound(double w, double d2) {
  const double t = w / std::sqrt(d2 - w * w);
  return std::min(t, kPi / 2);
}

// Rough bearings, only used to choose candidate rays, never as values.  The direction's
// "diamond angle" t = y / (|x| + |y|) (shifted to +-2 - t in the left half-plane) runs
// monotonically from -2 to 2 as the angle runs from -pi to pi; DirectionCell cuts that range
// into kAngleCells equal cells, and tables give the angle at the middle of each cell (RayFan).
// The angle moves at most 2 radians per pseudo-angle unit, so that is off by at most
// 4 / kAngleCells < 0.004 rad.  Branch-free with SSE2, as the quadrant decisions are coin flips
// to a branch predictor.  (dx, dy) = (0, 0) gives cell 0.
constexpr int kAngleCells = 1024;

[[gnu::always_inline]] inline int DirectionCell(double x, double y) {
  constexpr double kCellsPerUnit = kAngleCells / 4.0;
#if defined(__SSE2__)
  const __m128d sign = _mm_set_sd(-0.0), vx = _mm_set_sd(x), vy = _mm_set_sd(y);
  const __m128d l1 = _mm_add_sd(_mm_andnot_pd(sign, vx), _mm_andnot_pd(sign, vy));
  const __m128d t = _mm_div_sd(vy, _mm_max_sd(l1, _mm_set_sd(1e-300)));
  const __m128d left = _mm_sub_sd(_mm_or_pd(_mm_and_pd(sign, vy), _mm_set_sd(2.0)), t);
  const __m128d is_left = _mm_cmplt_sd(vx, _mm_setzero_pd());
  const __m128d pa = _mm_or_pd(_mm_and_pd(is_left, left), _mm_andnot_pd(is_left, t));
  const __m128d cell = _mm_min_sd(_mm_mul_sd(_mm_add_sd(pa, _mm_set_sd(2.0)),
                                             _mm_set_sd(kCellsPerUnit)),
                                  _mm_set_sd(kAngleCells - 1));
  return _mm_cvttsd_si32(cell);
#else
  const double l1 = std::max(std::fabs(x) + std::fabs(y), 1e-300);
  const double t = y / l1;
  const double pa = x < 0.0 ? std::copysign(2.0, y) - t : t;
  return static_cast<int>(std::min((pa + 2.0) * kCellsPerUnit, kAngleCells - 1.0));
#endif
}

// floor and ceil for |x| < 2^31 without a libm call (baseline x86-64 has no SSE4.1 round).
int FloorInt(double x) {
  const int i = static_cast<int>(x);  // truncates toward zero
  return i > x ? i - 1 : i;
}
int CeilInt(double x) {
  const int i = static_cast<int>(x);
  return i < x ? i + 1 : i;
}

enum SensedClass { kObstacle = 0, kFood = 1, kPoison = 2, kPursuers = 3 };

// Constants of the ray search for one class of sensed objects, fixed at construction.
struct SenseClass {
  SenseClass() = default;
  SenseClass(const MadrlWaterworldConfig& cfg, double radius) {
    // REF quirk: the ray's half-width is the sensing pursuer's radius and the range test ignores
    // the object's size; fixed: both use the object's radius.
    w = cfg.ref_sensor_radius ? static_cast<double>(cfg.radius) : radius;
    limit = cfg.ref_sensor_radius ? cfg.sensor_range : cfg.sensor_range + radius;
    // A seen centre has 0 <= s <= limit along the ray and lies within w of it, so d^2 <= limit^2
    // + w^2 (the slack covers the rounding of the test itself).
    reach2 = (limit * limit + w * w) * (1.0 + 1e-9);
    reach = std::sqrt(reach2);
    close_d2 = w * w * (1.0 + 1e-6);
    // Beyond two_ray_d2 the disc subtends asin(w / d) <= spacing - slack, so at most the two
    // rays bracketing its (rough) bearing can see it.  Needs spacing - slack below a right angle.
    const double margin = 2.0 * kPi / cfg.n_sensors - kAngleSlack;
    const bool usable = cfg.n_sensors >= 4 && margin > 0.0 && margin < kPi / 2;
    const double sin_margin = usable ? std::sin(margin) : 1.0;
    two_ray_d2 = usable ? w * w / (sin_margin * sin_margin) * (1.0 + 1e-6) : 1e300;
  }
  double w = 0.0;           // ray half-width
  double limit = 0.0;       // largest projection along a ray that counts as seen
  double reach = 0.0;       // farthest centre that any ray can see
  double reach2 = 0.0;      // its square, with slack
  double close_d2 = 0.0;    // closer than this every ray is a candidate
  double two_ray_d2 = 0.0;  // farther than this only two rays are
};

constexpr double kUnseen = std::numeric_limits<double>::infinity();  // a ray that sees nothing

// Loops of the two shapes below are not vectorised by GCC for baseline x86-64, hence SSE2.
// out[k] = float(in[k]), or 0 where in[k] is kUnseen (when zero_unseen).
void ToFloat(const double* in, float* out, int n, bool zero_unseen) {
  int k = 0;
#if defined(__SSE2__)
  const __m128d unseen = _mm_set1_pd(kUnseen);
  const __m128d keep_all = _mm_castsi128_pd(_mm_set1_epi32(-1));
  for (; k + 2 <= n; k += 2) {
    const __m128d v = _mm_loadu_pd(in + k);
    const __m128d keep = zero_unseen ? _mm_cmpneq_pd(v, unseen) : keep_all;
    _mm_storel_pi(reinterpret_cast<__m64*>(out + k), _mm_cvtpd_ps(_mm_and_pd(v, keep)));
  }
#endif
  for (; k < n; ++k) out[k] = zero_unseen && in[k] == kUnseen ? 0.0f : static_cast<float>(in[k]);
}

void Fill(double* out, int n, double value) {
  int k = 0;
#if defined(__SSE2__)
  const __m128d v = _mm_set1_pd(value);
  for (; k + 2 <= n; k += 2) _mm_storeu_pd(out + k, v);
#endif
  for (; k < n; ++k) out[k] = value;
}

// One object offered to the rays of one pursuer: its offset, squared distance, velocity
// relative to the pursuer, and index (which only the exact scalar test reads).
struct Candidate {
  double dx, dy, d2, rel_vx, rel_vy;
  int j;
};

// The rays of a pursuer as coordinate arrays with one spare slot: slot k_rays repeats ray 0, so
// that the two rays around any bearing are adjacent slots (k, k + 1).  Results found in the spare
// slot are merged into slot 0 by RaySearch::Finish.  With the direction tables it depends on the
// sensor count only, so all envs of a handle share one.
struct RayFan {
  explicit RayFan(const MadrlWaterworldConfig& cfg) : RayFan(cfg.n_sensors) {}
  explicit RayFan(int k_rays) : k(k_rays), angle(kAngleCells), bracket(kAngleCells) {
    for (int i = 0; i <= k; ++i) {
      const double phi = 2.0 * kPi * (i % k) / k;
      x.push_back(std::cos(phi));
      y.push_back(std::sin(phi));
    }
    const double rays_per_radian = k / (2.0 * kPi);
    for (int c = 0; c < kAngleCells; ++c) {
      const double pa = (c + 0.5) * (4.0 / kAngleCells) - 2.0;
      const double py = std::fabs(pa) <= 1.0 ? pa : std::copysign(2.0, pa) - pa;
      const double px = std::fabs(pa) <= 1.0 ? 1.0 - std::fabs(py) : std::fabs(py) - 1.0;
      angle[c] = static_cast<float>(std::atan2(py, px));
      const int ray = FloorInt(angle[c] * rays_per_radian);  // |ray| <= k / 2
      bracket[c] = static_cast<int16_t>(ray < 0 ? ray + k : ray);
    }
  }
  int k;
  std::vector<double> x, y;
  std::vector<float> angle;       // rough angle of each direction cell, in [-pi, pi]
  std::vector<int16_t> bracket;   // the slot whose ray and the next bracket that angle
};

// The nearest object of one class along each ray of one pursuer (spec 2.3): each ray keeps the
// sensed object with the smallest projection s, the lowest index on ties, and its speed along
// the ray relative to the pursuer.  Unseen rays hold kUnseen and speed 0.  The constants live in
// members copied at construction, so that stores to the result arrays (which the compiler cannot
// tell apart from other doubles) never force them to be reloaded.
class RaySearch {
 public:
  RaySearch(const SenseClass& c, const RayFan& fan, double* best_s, int* best_index,
            double* best_speed)
      : c_(c), ray_x_(fan.x.data()), ray_y_(fan.y.data()), angles_(fan.angle.data()),
        brackets_(fan.bracket.data()), k_rays_(fan.k), best_s_(best_s),
        best_index_(best_index), best_speed_(best_speed) {
    Clear();
  }

  // Every ray unseen (on construction, and before the exact pass after a tie).
  void Clear() {
    Fill(best_s_, k_rays_ + 1, kUnseen);
    Fill(best_speed_, k_rays_ + 1, 0.0);
  }

  // Whether a candidate at squared distance d2 can be seen at all, and if so whether only the
  // two rays around its bearing can see it.
  bool InReach(double d2) const { return d2 <= c_.reach2; }
  bool Far(double d2) const { return d2 > c_.two_ray_d2; }

  // A far candidate: only the two rays bracketing its bearing, slots k and k + 1 from
  // BracketingRay.  Finding k is a long chain of dependent instructions, which the tests would
  // wait on, so Observe finds it a few candidates ahead (and near windows all beforehand).
  void OfferFar(int k, const Candidate& o) { TestPair(k, o); }

  // The slot k in [0, k_rays) whose ray and the next bracket the (rough) bearing of (dx, dy).
  int BracketingRay(double dx, double dy) const { return brackets_[DirectionCell(dx, dy)]; }

  // A near candidate: every ray within its angular half-width (all rays when very close), the
  // slots k0 .. k1 (mod k_rays) from NearWindow.
  void NearWindow(double dx, double dy, double d2, int* k0_out, int* k1_out) const {
    const int k_rays = k_rays_;
    const double rays_per_radian = k_rays / (2.0 * kPi);
    int k0 = 0, k1 = k_rays - 1;
    // Within the ray half-width (d2 <= close_d2) the disc covers the pursuer's centre: every ray
    // pointing less than a right angle away can see it, those pointing further have s < 0 (but
    // at a vanishing distance rounding decides, so there all rays are tried).
    if (d2 > kVanishingD2) {
      const double theta = angles_[DirectionCell(dx, dy)];  // in [-pi, pi], so k0 >= -k_rays
      const double bound = d2 > c_.close_d2 ? HalfAngleBound(c_.w, d2) : kPi / 2;
      const double half = bound + kAngleSlack;
      // Rays k whose angle k / rays_per_radian lies in [theta - half, theta + half].
      k0 = CeilInt((theta - half) * rays_per_radian);
      k1 = FloorInt((theta + half) * rays_per_radian);
      if (k1 - k0 >= k_rays) k0 = 0, k1 = k_rays - 1;
    }
    *k0_out = k0;
    *k1_out = k1;
  }
  void OfferNear(int k0, int k1, const Candidate& o) {
    const int k_rays = k_rays_;
    // Two slots at a time: the last pair may take one ray past k1 (or the spare slot), which is
    // harmless, as TestPair is the exact test and the interval only narrows the search.
    for (int kk = k0; kk <= k1; kk += 2)
      TestPair(kk < 0 ? kk + k_rays : (kk >= k_rays ? kk - k_rays : kk), o);
  }

  void Offer(const Candidate& o) {
    if (!InReach(o.d2)) return;
    if (Far(o.d2)) {
      OfferFar(BracketingRay(o.dx, o.dy), o);
    } else {
      int k0, k1;
      NearWindow(o.dx, o.dy, o.d2, &k0, &k1);
      OfferNear(k0, k1, o);
    }
  }

  // Folds the spare slot into ray 0 and says whether the results stand.  The SSE2 tests keep
  // no object indices, so an exact tie between two objects on one ray (which the lowest index
  // must decide) makes this false; the caller then offers every candidate again through Clear
  // and OfferExact.  A tie of the same outcome (equal s and speed: one object seen through
  // slot 0 and the spare) needs no decision.
  bool Finish() {
    const int k = k_rays_;
    const double s = best_s_[k], best = best_s_[0];
#if defined(__SSE2__)
    if (s == best && s != kUnseen && best_speed_[k] != best_speed_[0]) return false;
    if (s < best) {
      best_s_[0] = s;
      best_speed_[0] = best_speed_[k];
    }
    return ties_ == 0;
#else
    if (s < best || (s == best && s != kUnseen && best_index_[k] < best_index_[0])) {
      best_s_[0] = s;
      best_index_[0] = best_index_[k];
      best_speed_[0] = best_speed_[k];
    }
    return true;
#endif
  }

  // The exact pass after a tie: every ray for every candidate, with the lowest-index rule.
  void OfferExact(const Candidate& o) {
    if (!InReach(o.d2)) return;
    for (int k = 0; k < k_rays_; ++k) TestExact(k, o);
  }

 private:
  // Fan slots k and k + 1 see the object if it passes within the half-width, in front, within
  // the limit; each takes it if nearer than its best so far.  Branch-free with SSE2, where exact
  // ties are only flagged for Finish.
  void TestPair(int k, const Candidate& o) {
#if defined(__SSE2__)
    const __m128d rx = _mm_loadu_pd(ray_x_ + k), ry = _mm_loadu_pd(ray_y_ + k);
    const __m128d s =
        _mm_add_pd(_mm_mul_pd(rx, _mm_set1_pd(o.dx)), _mm_mul_pd(ry, _mm_set1_pd(o.dy)));
    const __m128d perp2 = _mm_sub_pd(_mm_set1_pd(o.d2), _mm_mul_pd(s, s));
    const __m128d seen = _mm_and_pd(
        _mm_and_pd(_mm_cmpge_pd(s, _mm_setzero_pd()), _mm_cmple_pd(s, limit_)),
        _mm_cmple_pd(perp2, w2_));
    const __m128d best = _mm_loadu_pd(best_s_ + k);
    ties_ |= _mm_movemask_pd(_mm_and_pd(seen, _mm_cmpeq_pd(s, best)));
    const __m128d take = _mm_and_pd(seen, _mm_cmplt_pd(s, best));
    const __m128d speed = _mm_add_pd(_mm_mul_pd(rx, _mm_set1_pd(o.rel_vx)),
                                     _mm_mul_pd(ry, _mm_set1_pd(o.rel_vy)));
    const __m128d old_speed = _mm_loadu_pd(best_speed_ + k);
    _mm_storeu_pd(best_s_ + k, _mm_or_pd(_mm_and_pd(take, s), _mm_andnot_pd(take, best)));
    _mm_storeu_pd(best_speed_ + k,
                  _mm_or_pd(_mm_and_pd(take, speed), _mm_andnot_pd(take, old_speed)));
#else
    TestExact(k, o);
    TestExact(k + 1, o);
#endif
  }

  // The same test for one slot in plain scalar code, with the lowest-index rule on ties (the
  // index is kept only by this test).
  void TestExact(int k, const Candidate& o) {
    const double s = ray_x_[k] * o.dx + ray_y_[k] * o.dy;
    if (s < 0.0 || s > c_.limit || o.d2 - s * s > c_.w * c_.w) return;
    if (s > best_s_[k] || (s == best_s_[k] && o.j > best_index_[k])) return;
    best_s_[k] = s;
    best_index_[k] = o.j;
    best_speed_[k] = ray_x_[k] * o.rel_vx + ray_y_[k] * o.rel_vy;
  }

  const SenseClass c_;
#if defined(__SSE2__)
  const __m128d limit_ = _mm_set1_pd(c_.limit), w2_ = _mm_set1_pd(c_.w * c_.w);
#endif
  const double* ray_x_;
  const double* ray_y_;
  const float* angles_;
  const int16_t* brackets_;
  const int k_rays_;
  double* best_s_;
  int* best_index_;
  double* best_speed_;
  int ties_ = 0;  // lanes that met an exact tie (SSE2)
};

// Per-step results of one world, handed back to the batch loop (there is no terminal state).
struct WaterworldOutcome : StepOutcome {
  int food = 0, poison = 0;  // items caught this step
};

class WaterworldWorld : public BatchWorld {
 public:
  using Config = MadrlWaterworldConfig;
  using StepOut = MadrlWaterworldStepOut;
  using Shared = RayFan;
  struct Inputs {
    const float* actions;  // [N, 2]
  };

  static void ValidateConfig(const MadrlWaterworldConfig& c);
  static int NumAgents(const MadrlWaterworldConfig& c) { return c.n_pursuers; }
  static int ObsDim(const MadrlWaterworldConfig& c) {
    return (c.speed_features ? 7 : 4) * c.n_sensors + 2 + (c.include_id ? 1 : 0);
  }
  static void CheckInputs(const MadrlWaterworldConfig& c, const Inputs& in) {
    RequireNotNull(in.actions, "actions");
    const int64_t n_values = 2LL * c.num_envs * c.n_pursuers;
    for (int64_t k = 0; k < n_values; ++k)
      Require(std::isfinite(in.actions[k]), "actions must be finite");
  }
  static void CheckStepOut(const MadrlWaterworldStepOut& out) {
    RequireOutput(out.food_caught, "food_caught");
    RequireOutput(out.poison_caught, "poison_caught");
    RequireOutput(out.episode_food, "episode_food");
    RequireOutput(out.episode_poison, "episode_poison");
  }

  WaterworldWorld(const MadrlWaterworldConfig& cfg, const RayFan& rays) : cfg_(cfg), rays_(rays) {
    const double r = cfg.radius;
    InitGroup(&pursuers_, cfg.n_pursuers, r);
    InitGroup(&food_, cfg.n_evaders, 2.0 * r);
    InitGroup(&poison_, cfg.n_poison, 0.75 * r);
    const int k = cfg.n_sensors;
    // A bound on the farthest a sensed centre can be (range + object radius along the ray, plus
    // the ray's half-width across it), for the grid's shape only.
    const double widest = std::max(r, std::max(2.0 * r, 0.75 * r));
    const double reach = cfg.sensor_range + 2.0 * widest + r;
    const int objects = cfg.n_pursuers + cfg.n_evaders + cfg.n_poison;
    const int by_count = static_cast<int>(std::sqrt(static_cast<double>(objects)));
    grid_x_ = std::max(1, std::min({256, static_cast<int>(kColumnsPerReach / reach), by_count}));
    grid_y_ = std::max(1, std::min({256, static_cast<int>(kRowsPerReach / reach), 2 * by_count}));
    for (Group* g : {&pursuers_, &food_, &poison_}) {
      g->cell_start.assign(grid_x_ * grid_y_ + 1, 0);
      g->cursor.assign(grid_x_ * grid_y_, 0);
    }
    sense_[kObstacle] = SenseClass(cfg, cfg.obstacle_radius);
    sense_[kFood] = SenseClass(cfg, food_.radius);
    sense_[kPoison] = SenseClass(cfg, poison_.radius);
    sense_[kPursuers] = SenseClass(cfg, pursuers_.radius);
    zero_actions_.assign(2 * cfg.n_pursuers, 0.0f);
    best_s_.resize(k + 1);  // + the spare slot of RayFan
    best_speed_.resize(k + 1);
    best_index_.resize(k + 1);
    // Room for every item of the largest class, plus the lead padding of the far list.
    const int most = std::max({cfg.n_pursuers, cfg.n_evaders, cfg.n_poison}) + kFarLead + 1;
    far_.resize(most);
    near_.resize(most);
    window_first_.resize(most);
    window_last_.resize(most);
    local_.resize(cfg.n_pursuers);
    control_.resize(cfg.n_pursuers);
    touch_food_.resize(cfg.n_pursuers);
    touch_poison_.resize(cfg.n_pursuers);
    ate_.resize(cfg.n_pursuers);
    poisoned_.resize(cfg.n_pursuers);
    food_touches_.resize(cfg.n_evaders);
    poison_touches_.resize(cfg.n_poison);
  }

  void Seed(uint64_t seed, uint64_t index) { rng_.Seed(seed, index); }

  // Reset; writes the first observation into `rows`.
  void Reset(float* rows) {
    obstacle_ = cfg_.random_obstacle ? Vec2{rng_.Uniform(), rng_.Uniform()}
                                     : Vec2{cfg_.obstacle_x, cfg_.obstacle_y};
    for (int i = 0; i < cfg_.n_pursuers; ++i) {
      pursuers_.pos[i] = Place(pursuers_.radius);
      pursuers_.vel[i] = Vec2{};
    }
    // REF quirk kept: poison starts with the food speed (both default to 0.01).
    for (Group* g : {&food_, &poison_})
      for (size_t j = 0; j < g->pos.size(); ++j) {
        g->pos[j] = Place(g->radius);
        g->vel[j] = RandomVelocity(cfg_.evader_speed);
      }
    if (cfg_.reset_advances_one_step) {  // REF: reset returns the obs of a zero-action step
      WaterworldOutcome ignored;
      Advance(zero_actions_.data(), rows, &ignored);
    } else {
      for (Group* g : {&pursuers_, &food_, &poison_}) BuildGrid(g);
      Observe(rows, /*with_flags=*/false);
    }
    step_ = 0;
    ClearEpisode();
  }

  // One step of env `env`; writes its observation rows.
  WaterworldOutcome Step(const Inputs& in, int env, float* rows) {
    WaterworldOutcome outcome;
    Advance(in.actions + 2 * static_cast<size_t>(env) * cfg_.n_pursuers, rows, &outcome);
    outcome.truncated = step_ >= cfg_.max_cycles;
    return outcome;
  }

  const double* local_rewards() const { return local_.data(); }
  double global_reward() const { return team_; }

  void WriteStep(int env, const WaterworldOutcome& outcome,
                 const MadrlWaterworldStepOut& out) const {
    out.food_caught[env] = outcome.food;
    out.poison_caught[env] = outcome.poison;
  }

  void WriteEpisode(int env, const MadrlWaterworldStepOut& out) const {
    out.episode_food[env] = ep_food_;
    out.episode_poison[env] = ep_poison_;
  }

  void GetState(MadrlWaterworldState* s) const {
    s->obstacle[0] = obstacle_.x;
    s->obstacle[1] = obstacle_.y;
    CopyOut(pursuers_, s->pursuer_pos, s->pursuer_vel);
    CopyOut(food_, s->food_pos, s->food_vel);
    CopyOut(poison_, s->poison_pos, s->poison_vel);
    s->step = step_;
  }

  // Validates completely before changing anything, so a rejected state leaves the env intact.
  // Every state the dynamics can reach is accepted: pursuers stay in the arena, and inside the
  // obstacle only where a push-out through a wall left them on it (or without push-out); food
  // and poison leave the arena only with ref_corner_bounce.
  void SetState(const MadrlWaterworldState& s, float* rows) {
    // A clock at max_cycles or beyond would have ended the episode (and could overflow).
    Require(s.step >= 0 && s.step < cfg_.max_cycles, "state.step must be in [0, max_cycles)");
    auto finite = [](const double* v, size_t count) {
      for (size_t k = 0; k < count; ++k)
        if (!std::isfinite(v[k])) return false;
      return true;
    };
    Require(finite(s.obstacle, 2) && finite(s.pursuer_pos, 2 * pursuers_.pos.size()) &&
                finite(s.pursuer_vel, 2 * pursuers_.pos.size()) &&
                finite(s.food_pos, 2 * food_.pos.size()) &&
                finite(s.food_vel, 2 * food_.pos.size()) &&
                finite(s.poison_pos, 2 * poison_.pos.size()) &&
                finite(s.poison_vel, 2 * poison_.pos.size()),
            "state arrays must be finite");
    auto bounded = [](const double* v, size_t count) {
      for (size_t k = 0; k < count; ++k)
        if (std::fabs(v[k]) > kMaxVelocity) return false;
      return true;
    };
    Require(bounded(s.pursuer_vel, 2 * pursuers_.pos.size()) &&
                bounded(s.food_vel, 2 * food_.pos.size()) &&
                bounded(s.poison_vel, 2 * poison_.pos.size()),
            "state velocities must be within [-1e6, 1e6]");
    Require(InArena(s.obstacle[0], s.obstacle[1]), "state.obstacle must lie in the arena [0, 1]^2");
    const Vec2 obstacle{s.obstacle[0], s.obstacle[1]};
    Require(FreeShare(obstacle, PlaceClearance(cfg_)) >= kMinFreeShare,
            "state.obstacle leaves too little of the arena to respawn objects in");
    const double inside = static_cast<double>(cfg_.obstacle_radius) * (1.0 - 1e-9);
    for (size_t i = 0; i < pursuers_.pos.size(); ++i) {
      const double x = s.pursuer_pos[2 * i], y = s.pursuer_pos[2 * i + 1];
      Require(InArena(x, y), "state.pursuer_pos must lie in the arena [0, 1]^2");
      const bool on_wall = x == 0.0 || x == 1.0 || y == 0.0 || y == 1.0;
      const double dx = x - obstacle.x, dy = y - obstacle.y;
      Require(cfg_.ref_obstacle_no_pushout || on_wall || std::sqrt(dx * dx + dy * dy) >= inside,
              "state.pursuer_pos has a pursuer inside the obstacle");
    }
    auto items_in_arena = [&](const double* pos, size_t n, const char* what) {
      for (size_t j = 0; j < n; ++j)
        if (!InArena(pos[2 * j], pos[2 * j + 1]))
          throw Error(MADRL_ERR_ARG, std::string(what) + " must lie in the arena [0, 1]^2 (only "
                                                         "ref_corner_bounce lets items leave it)");
    };
    if (!cfg_.ref_corner_bounce) {
      items_in_arena(s.food_pos, food_.pos.size(), "state.food_pos");
      items_in_arena(s.poison_pos, poison_.pos.size(), "state.poison_pos");
    }
    obstacle_ = Vec2{s.obstacle[0], s.obstacle[1]};
    CopyIn(&pursuers_, s.pursuer_pos, s.pursuer_vel);
    CopyIn(&food_, s.food_pos, s.food_vel);
    CopyIn(&poison_, s.poison_pos, s.poison_vel);
    step_ = s.step;
    ClearEpisode();
    for (Group* g : {&pursuers_, &food_, &poison_}) BuildGrid(g);
    Observe(rows, /*with_flags=*/false);
  }

 private:
  // The physics of one step (steps 1-10); writes the observation rows and reports the catches.
  void Advance(const float* actions, float* rows, WaterworldOutcome* caught) {
    MovePursuers(actions);
    for (Group* g : {&pursuers_, &food_, &poison_}) BounceOffObstacle(g);
    for (Group* g : {&pursuers_, &food_, &poison_}) BuildGrid(g);
    caught->food = Contacts(food_, cfg_.n_coop, &food_touches_, &touch_food_, &ate_);
    caught->poison = Contacts(poison_, 1, &poison_touches_, &touch_poison_, &poisoned_);
    Observe(rows, /*with_flags=*/true);
    int encountered = 0;
    for (int j = 0; j < cfg_.n_evaders; ++j) encountered += food_touches_[j] > 0;
    Respawn(&food_, food_touches_, cfg_.n_coop, cfg_.evader_speed);
    Respawn(&poison_, poison_touches_, 1, cfg_.poison_speed);
    Rewards(caught->food, caught->poison, encountered);
    for (Group* g : {&food_, &poison_}) MoveAndBounce(g);
    ++step_;
    ep_food_ += caught->food;
    ep_poison_ += caught->poison;
  }

  static void InitGroup(Group* g, int n, double radius) {
    g->radius = radius;
    g->pos.assign(n, Vec2{});
    g->vel.assign(n, Vec2{});
    g->items.assign(n, 0);
    for (auto* v : {&g->sx, &g->sy, &g->svx, &g->svy}) v->assign(n + 1, 0.0);
    g->slot_of.assign(n, 0);
    g->cell_of.assign(n, 0);
  }
  static void CopyOut(const Group& g, double* pos, double* vel) {
    for (size_t j = 0; j < g.pos.size(); ++j) {
      pos[2 * j] = g.pos[j].x;
      pos[2 * j + 1] = g.pos[j].y;
      vel[2 * j] = g.vel[j].x;
      vel[2 * j + 1] = g.vel[j].y;
    }
  }
  static void CopyIn(Group* g, const double* pos, const double* vel) {
    for (size_t j = 0; j < g->pos.size(); ++j) {
      g->pos[j] = Vec2{pos[2 * j], pos[2 * j + 1]};
      g->vel[j] = Vec2{vel[2 * j], vel[2 * j + 1]};
    }
  }

  void ClearEpisode() { ep_food_ = ep_poison_ = 0; }

  // Uniform position whose centre is farther than 2 * radius + R_o from the obstacle centre.
  Vec2 Place(double radius) {
    const double clearance = 2.0 * radius + cfg_.obstacle_radius;
    for (int t = 0; t < kPlaceTries; ++t) {
      const double x = rng_.Uniform();
      const double y = rng_.Uniform();
      const double dx = x - obstacle_.x, dy = y - obstacle_.y;
      if (std::sqrt(dx * dx + dy * dy) > clearance) return Vec2{x, y};
    }
    throw Error(MADRL_ERR_STATE, "could not place an object away from the obstacle");
  }

  Vec2 RandomVelocity(double speed) {
    const double vx = (rng_.Uniform() - 0.5) * speed;
    const double vy = (rng_.Uniform() - 0.5) * speed;
    return Vec2{vx, vy};
  }

  // Steps 1-3: accelerate, move, pay the control penalty, stop at the walls.
  void MovePursuers(const float* actions) {
    const double scale = cfg_.action_scale;
    for (int i = 0; i < cfg_.n_pursuers; ++i) {
      double ax = actions[2 * i], ay = actions[2 * i + 1];
      if (cfg_.clip_actions) {
        ax = std::clamp(ax, -1.0, 1.0);
        ay = std::clamp(ay, -1.0, 1.0);
      }
      const double dvx = scale * ax, dvy = scale * ay;
      Vec2& v = pursuers_.vel[i];
      Vec2& p = pursuers_.pos[i];
      v.x += dvx;
      v.y += dvy;
      p.x += v.x;
      p.y += v.y;
      control_[i] = static_cast<double>(cfg_.control_penalty) * (dvx * dvx + dvy * dvy);
      StopAtWall(&p.x, &v.x);
      StopAtWall(&p.y, &v.y);
    }
  }
  static void StopAtWall(double* p, double* v) {
    if (*p < 0.0) {
      *p = 0.0;
      *v = 0.0;
    } else if (*p > 1.0) {
      *p = 1.0;
      *v = 0.0;
    }
  }

  // Step 4: objects touching the obstacle reverse (pursuers and food at half speed, poison at
  // full speed) and, unless the REF quirk is kept, are pushed back onto its surface.
  void BounceOffObstacle(Group* g) {
    const double factor = g == &poison_ ? -1.0 : -0.5;
    const double contact = g->radius + cfg_.obstacle_radius;
    for (size_t j = 0; j < g->pos.size(); ++j) {
      Vec2& p = g->pos[j];
      const double dx = p.x - obstacle_.x, dy = p.y - obstacle_.y;
      const double d = std::sqrt(dx * dx + dy * dy);
      if (d > contact) continue;
      g->vel[j].x *= factor;
      g->vel[j].y *= factor;
      if (cfg_.ref_obstacle_no_pushout) continue;
      if (d > 0.0) {
        p.x = obstacle_.x + dx / d * contact;
        p.y = obstacle_.y + dy / d * contact;
      } else {
        p.x = obstacle_.x + contact;
        p.y = obstacle_.y;
      }
      // A pursuer pushed out through a wall stops at the wall (food and poison reflect off the
      // walls when they move).
      if (g == &pursuers_) {
        StopAtWall(&p.x, &g->vel[j].x);
        StopAtWall(&p.y, &g->vel[j].y);
      }
    }
  }

  // The column (row) of coordinate v; truncation equals floor after the clamp (negative values
  // land in cell 0 either way).
  static int CellOf(double v, int cells) {
    return std::clamp(static_cast<int>(std::clamp(v, -1.0, 2.0) * cells), 0, cells - 1);
  }
  int CellX(double v) const { return CellOf(v, grid_x_); }
  int CellY(double v) const { return CellOf(v, grid_y_); }

  // Counting sort of a group's items into grid buckets (no allocation).
  void BuildGrid(Group* g) {
    std::fill(g->cell_start.begin(), g->cell_start.end(), 0);
    const int n = static_cast<int>(g->pos.size());
    for (int j = 0; j < n; ++j) {
      const int c = CellX(g->pos[j].x) * grid_y_ + CellY(g->pos[j].y);
      g->cell_of[j] = c;
      ++g->cell_start[c + 1];
    }
    for (size_t c = 1; c < g->cell_start.size(); ++c) g->cell_start[c] += g->cell_start[c - 1];
    std::copy(g->cell_start.begin(), g->cell_start.end() - 1, g->cursor.begin());
    for (int j = 0; j < n; ++j) {
      const int k = g->cursor[g->cell_of[j]]++;
      g->items[k] = j;
      g->slot_of[j] = k;
      g->sx[k] = g->pos[j].x;
      g->sy[k] = g->pos[j].y;
      g->svx[k] = g->vel[j].x;
      g->svy[k] = g->vel[j].y;
    }
  }

  // Calls run(begin, end) for the bucket slots of `g` in each grid column of the cells that meet
  // the square of half-side `reach` around p: the cells of one column are consecutive buckets,
  // so they are one contiguous run of slots.  Edge cells extend to infinity, as CellOf clamps,
  // so items outside the unit square are still found.
  template <typename Run>
  void ForColumnRuns(const Group& g, const Vec2& p, double reach, Run&& run) const {
    const double r = reach * (1.0 + 1e-6) + 1e-9;
    const int y0 = CellY(p.y - r), y1 = CellY(p.y + r) + 1;
    const int* start = g.cell_start.data();
    for (int x = CellX(p.x - r); x <= CellX(p.x + r); ++x)
      run(start[x * grid_y_ + y0], start[x * grid_y_ + y1]);
  }

  // Sorts the bucket slots of `g` within sensing reach of p into far and near lists
  // (SenseClass::two_ray_d2) and returns their lengths.  Each slot is written to both lists and
  // counted in at most one, so nothing branches on the (unpredictable) outcome; with SSE2 two
  // slots at a time.
  void Classify(const Group& g, const Vec2& p, const SenseClass& c, int* far, int* near,
                int* n_far_out, int* n_near_out) const {
    const double* sx = g.sx.data();
    const double* sy = g.sy.data();
    // Counted in locals of the run: a counter the far/near stores might alias would live in
    // memory.
    int n_far = 0, n_near = 0;
#if defined(__SSE2__)
    const __m128d px = _mm_set1_pd(p.x), py = _mm_set1_pd(p.y);
    const __m128d reach2 = _mm_set1_pd(c.reach2), two_ray_d2 = _mm_set1_pd(c.two_ray_d2);
#endif
    ForColumnRuns(g, p, c.reach, [&](int k, int end) {
      int nf = n_far, nn = n_near;
#if defined(__SSE2__)
      // An odd run also reads slot `end` (another cell's, or the padding slot) and masks it out.
      for (; k < end; k += 2) {
        const __m128d dx = _mm_sub_pd(_mm_loadu_pd(sx + k), px);
        const __m128d dy = _mm_sub_pd(_mm_loadu_pd(sy + k), py);
        const __m128d d2 = _mm_add_pd(_mm_mul_pd(dx, dx), _mm_mul_pd(dy, dy));
        int in = _mm_movemask_pd(_mm_cmple_pd(d2, reach2));
        in &= k + 1 < end ? 3 : 1;
        const int is_far = in & _mm_movemask_pd(_mm_cmpgt_pd(d2, two_ray_d2));
        const int is_near = in & ~is_far;
        far[nf] = k;
        near[nn] = k;
        nf += is_far & 1;
        nn += is_near & 1;
        far[nf] = k + 1;
        near[nn] = k + 1;
        nf += is_far >> 1;
        nn += is_near >> 1;
      }
#else
      for (; k < end; ++k) {
        const double dx = sx[k] - p.x, dy = sy[k] - p.y;
        const double d2 = dx * dx + dy * dy;
        const bool in = d2 <= c.reach2;
        const bool is_far = d2 > c.two_ray_d2;
        far[nf] = k;
        near[nn] = k;
        nf += in & is_far;
        nn += in & !is_far;
      }
#endif
      n_far = nf;
      n_near = nn;
    });
    *n_far_out = n_far;
    *n_near_out = n_near;
  }

  // Calls fn(slot) for every bucket slot of `g` in the cells that meet the square of half-side
  // `reach` around p (contacts, far shorter than the sensing reach).
  template <typename Fn>
  void ForNear(const Group& g, const Vec2& p, double reach, Fn&& fn) const {
    ForColumnRuns(g, p, reach, [&](int begin, int end) {
      for (int k = begin; k < end; ++k) fn(k);
    });
  }

  // Contact test of the reference (sqrt compared with the contact distance), behind a cheap
  // conservative rejection of pairs that are clearly apart.
  static bool Touches(const Vec2& pursuer, double x, double y, double contact) {
    const double dx = x - pursuer.x, dy = y - pursuer.y;
    const double d2 = dx * dx + dy * dy;
    if (d2 > contact * contact * (1.0 + 1e-9)) return false;
    return std::sqrt(d2) <= contact;
  }

  // Step 5 for one object class: per-item touch counts, each pursuer's "touching any" flag and
  // its "touching a caught item" flag.  Returns the number of caught items.
  int Contacts(const Group& g, int needed, std::vector<int>* touches, std::vector<uint8_t>* any,
               std::vector<uint8_t>* caught_any) {
    const double contact = cfg_.radius + g.radius;
    std::fill(touches->begin(), touches->end(), 0);
    for (int i = 0; i < cfg_.n_pursuers; ++i) {
      const Vec2& p = pursuers_.pos[i];
      bool touching = false;
      ForNear(g, p, contact, [&](int k) {
        if (Touches(p, g.sx[k], g.sy[k], contact)) {
          ++(*touches)[g.items[k]];
          touching = true;
        }
      });
      (*any)[i] = touching;
    }
    int caught = 0;
    for (int c : *touches) caught += c >= needed;
    for (int i = 0; i < cfg_.n_pursuers; ++i) {
      const Vec2& p = pursuers_.pos[i];
      bool ate = false;
      if ((*any)[i])
        ForNear(g, p, contact, [&](int k) {
          ate = ate || ((*touches)[g.items[k]] >= needed && Touches(p, g.sx[k], g.sy[k], contact));
        });
      (*caught_any)[i] = ate;
    }
    return caught;
  }

  // Step 7: caught items get new positions and velocities, in index order.
  void Respawn(Group* g, const std::vector<int>& touches, int needed, double speed) {
    for (size_t j = 0; j < g->pos.size(); ++j) {
      if (touches[j] < needed) continue;
      g->pos[j] = Place(g->radius);
      g->vel[j] = RandomVelocity(speed);
    }
  }

  // Step 9: local rewards and the team reward (REF: the sum of team events and controls).
  void Rewards(int food_caught, int poison_caught, int encountered) {
    const int n = cfg_.n_pursuers;
    for (int i = 0; i < n; ++i) {
      double local = control_[i];
      local += static_cast<double>(cfg_.food_reward) * (ate_[i] ? 1.0 : 0.0);
      local += static_cast<double>(cfg_.poison_reward) * (poisoned_[i] ? 1.0 : 0.0);
      local += static_cast<double>(cfg_.encounter_reward) * (touch_food_[i] ? 1.0 : 0.0);
      local_[i] = local;
    }
    double team = 0.0;
    if (cfg_.team_reward_sum) {
      team += food_caught * static_cast<double>(cfg_.food_reward);
      team += poison_caught * static_cast<double>(cfg_.poison_reward);
      team += encountered * static_cast<double>(cfg_.encounter_reward);
      for (int i = 0; i < n; ++i) team += control_[i];
    } else {
      for (int i = 0; i < n; ++i) team += local_[i];
      team /= n;
    }
    team_ = team;
  }

  // Step 10: drift, bouncing off the walls (REF quirk: only when both coordinates are out).
  void MoveAndBounce(Group* g) {
    for (size_t j = 0; j < g->pos.size(); ++j) {
      Vec2& p = g->pos[j];
      Vec2& v = g->vel[j];
      p.x += v.x;
      p.y += v.y;
      if (cfg_.ref_corner_bounce) {
        const bool out_x = p.x < 0.0 || p.x > 1.0, out_y = p.y < 0.0 || p.y > 1.0;
        if (out_x && out_y) {
          v.x = -v.x;
          v.y = -v.y;
        }
      } else {
        Reflect(&p.x, &v.x);
        Reflect(&p.y, &v.y);
      }
    }
  }
  static void Reflect(double* p, double* v) {
    if (*p < 0.0) {
      *p = 0.0;
      *v = -*v;
    } else if (*p > 1.0) {
      *p = 1.0;
      *v = -*v;
    }
  }

  // Writes the distance (and speed) features of one class into a row: 0 where no object is
  // seen (unseen rays hold kUnseen and speed 0).
  void WriteClass(float* dist, float* speed) const {
    ToFloat(best_s_.data(), dist, cfg_.n_sensors, /*zero_unseen=*/true);
    if (speed) ToFloat(best_speed_.data(), speed, cfg_.n_sensors, /*zero_unseen=*/false);
  }

  // Sensing (spec 2.3): per pursuer the obstacle, food, poison and other-pursuer channels, then
  // the touch flags of this step's contacts and the 1-based id.
  void Observe(float* rows, bool with_flags) {
    const int k = cfg_.n_sensors, dim = ObsDim(cfg_);
    const bool speed = cfg_.speed_features;
    for (int i = 0; i < cfg_.n_pursuers; ++i) {
      float* out = rows + static_cast<size_t>(i) * dim;
      const Vec2& p = pursuers_.pos[i];
      const Vec2& v = pursuers_.vel[i];
      const double odx = obstacle_.x - p.x, ody = obstacle_.y - p.y;
      RaySearch obstacle = Search(kObstacle);
      const Candidate the_obstacle{odx, ody, odx * odx + ody * ody, 0.0 - v.x, 0.0 - v.y, 0};
      obstacle.Offer(the_obstacle);
      if (!obstacle.Finish()) {
        obstacle.Clear();
        obstacle.OfferExact(the_obstacle);
      }
      WriteClass(out, nullptr);  // the obstacle has no speed feature
      float* slot = out + k;
      for (const int c : {kFood, kPoison, kPursuers}) {
        ObserveClass(c, i, slot, speed ? slot + k : nullptr);
        slot += speed ? 2 * k : k;
      }
      slot[0] = with_flags && touch_food_[i] ? 1.0f : 0.0f;
      slot[1] = with_flags && touch_poison_[i] ? 1.0f : 0.0f;
      if (cfg_.include_id) slot[2] = static_cast<float>(i + 1);
    }
  }

  RaySearch Search(int c) {
    return RaySearch(sense_[c], rays_, best_s_.data(), best_index_.data(), best_speed_.data());
  }

  // The distance (and speed) channel of class c for pursuer i.
  void ObserveClass(int c, int i, float* dist, float* speed) {
    const Group& g = c == kFood ? food_ : (c == kPoison ? poison_ : pursuers_);
    const Vec2& p = pursuers_.pos[i];
    const Vec2& v = pursuers_.vel[i];
    RaySearch rays = Search(c);
    int* far = far_.data();
    int* near = near_.data();
    int n_far, n_near;
    // A pursuer does not sense itself: its own slot is parked at infinity meanwhile.
    double* own_x = c == kPursuers ? &pursuers_.sx[pursuers_.slot_of[i]] : nullptr;
    if (own_x) *own_x = kUnseen;
    Classify(g, p, sense_[c], far, near, &n_far, &n_near);
    if (own_x) *own_x = p.x;
    auto candidate = [&](int slot_k) {
      const double dx = g.sx[slot_k] - p.x, dy = g.sy[slot_k] - p.y;
      const double rel_vx = g.svx[slot_k] - v.x, rel_vy = g.svy[slot_k] - v.y;
      return Candidate{dx, dy, dx * dx + dy * dy, rel_vx, rel_vy, g.items[slot_k]};
    };
    auto bracket = [&](int slot_k) {
      return rays.BracketingRay(g.sx[slot_k] - p.x, g.sy[slot_k] - p.y);
    };
    if (n_far > 0) {  // bracketing rays found kFarLead candidates ahead of their tests
      for (int q = n_far; q < n_far + kFarLead; ++q) far[q] = far[n_far - 1];
      int ahead[kFarLead];
      for (int q = 0; q < kFarLead; ++q) ahead[q] = bracket(far[q]);
      for (int q = 0; q < n_far; ++q) {
        const int next = bracket(far[q + kFarLead]);
        rays.OfferFar(ahead[0], candidate(far[q]));
        for (int m = 0; m + 1 < kFarLead; ++m) ahead[m] = ahead[m + 1];
        ahead[kFarLead - 1] = next;
      }
    }
    int* first = window_first_.data();
    int* last = window_last_.data();
    for (int q = 0; q < n_near; ++q) {
      const double dx = g.sx[near[q]] - p.x, dy = g.sy[near[q]] - p.y;
      rays.NearWindow(dx, dy, dx * dx + dy * dy, first + q, last + q);
    }
    for (int q = 0; q < n_near; ++q) rays.OfferNear(first[q], last[q], candidate(near[q]));
    if (!rays.Finish()) {  // an exact tie: the whole class again, with the index rule
      rays.Clear();
      for (int q = 0; q < n_far; ++q) rays.OfferExact(candidate(far[q]));
      for (int q = 0; q < n_near; ++q) rays.OfferExact(candidate(near[q]));
    }
    WriteClass(dist, speed);
  }

  const MadrlWaterworldConfig& cfg_;
  Rng rng_;
  Vec2 obstacle_;
  Group pursuers_, food_, poison_;
  const RayFan& rays_;  // shared by the handle's envs
  int grid_x_ = 1, grid_y_ = 1;
  int step_ = 0;
  // Per-step scratch, sized at construction.
  std::vector<double> best_s_, best_speed_;
  std::vector<int> best_index_;
  std::vector<int> far_, near_;  // bucket slots, per class and pursuer, with spares
  std::vector<int> window_first_, window_last_;  // the near slots' ray windows
  SenseClass sense_[4];  // indexed by kObstacle, kFood, kPoison, kPursuers
  std::vector<double> local_, control_;
  std::vector<uint8_t> touch_food_, touch_poison_, ate_, poisoned_;
  std::vector<int> food_touches_, poison_touches_;
  std::vector<float> zero_actions_;
  double team_ = 0.0;
  int ep_food_ = 0, ep_poison_ = 0;  // items caught in the episode
};

// Checked after the num_envs / num_threads checks every task shares (ValidateBatchConfig).
void WaterworldWorld::ValidateConfig(const MadrlWaterworldConfig& c) {
  Require(c.n_pursuers >= 1 && c.n_pursuers <= 100000, "n_pursuers must be in [1, 100000]");
  Require(c.n_evaders >= 0 && c.n_poison >= 0, "n_evaders and n_poison must be >= 0");
  Require(c.n_coop >= 1 && c.n_coop <= c.n_pursuers,
          "n_coop must be in [1, n_pursuers] (more could never catch food)");
  Require(c.n_sensors >= 1 && c.n_sensors <= 4096, "n_sensors must be in [1, 4096]");
  Require(c.max_cycles >= 1, "max_cycles must be >= 1");
  Require(c.sensor_range > 0.0f && c.sensor_range <= 2.0f, "sensor_range must be in (0, 2]");
  Require(c.radius > 0.0f && c.radius < 0.1f, "radius must be in (0, 0.1)");
  Require(c.obstacle_radius >= 0.0f && c.obstacle_radius < 0.4f,
          "obstacle_radius must be in [0, 0.4)");
  const float values[] = {c.obstacle_x,       c.obstacle_y,      c.food_reward,
                          c.poison_reward,    c.encounter_reward, c.control_penalty,
                          c.action_scale,     c.evader_speed,    c.poison_speed};
  for (float v : values) Require(std::isfinite(v), "config values must be finite");
  Require(c.local_ratio >= 0.0f && c.local_ratio <= 1.0f, "local_ratio must be in [0, 1]");
  Require(std::fabs(c.evader_speed) <= kMaxSpeed && std::fabs(c.poison_speed) <= kMaxSpeed,
          "evader_speed and poison_speed must be within [-1e6, 1e6]");
  Require(InArena(c.obstacle_x, c.obstacle_y), "obstacle_x and obstacle_y must be in [0, 1]");
  // Place must always find room: the worst obstacle position is the arena's centre (a random
  // obstacle can land there), else the configured one.
  const Vec2 worst = c.random_obstacle ? Vec2{0.5, 0.5} : Vec2{c.obstacle_x, c.obstacle_y};
  Require(FreeShare(worst, PlaceClearance(c)) >= kMinFreeShare,
          "obstacle_radius and radius leave too little of the arena to place objects in "
          "(objects keep 2 * their radius + obstacle_radius from the obstacle's centre)");
}

// Every array of a state (the sizes are the caller's responsibility, as documented).
void RequireStateArrays(const MadrlWaterworldState* state) {
  RequireNotNull(state, "state");
  RequireNotNull(state->obstacle, "state->obstacle");
  RequireNotNull(state->pursuer_pos, "state->pursuer_pos");
  RequireNotNull(state->pursuer_vel, "state->pursuer_vel");
  RequireNotNull(state->food_pos, "state->food_pos");
  RequireNotNull(state->food_vel, "state->food_vel");
  RequireNotNull(state->poison_pos, "state->poison_pos");
  RequireNotNull(state->poison_vel, "state->poison_vel");
}

// One env of either dynamics (the config's `dynamics`): the REF world above or waterworld_v4's
// (waterworld_v4.hpp).  Batch sees one world type; each call goes to the one that exists.
class WaterworldAnyWorld : public BatchWorld {
 public:
  using Config = MadrlWaterworldConfig;
  using StepOut = MadrlWaterworldStepOut;
  using Shared = RayFan;
  using Inputs = WaterworldWorld::Inputs;

  static bool IsV4(const Config& c) { return c.dynamics == 1; }
  static void ValidateConfig(const Config& c) {
    Require(c.dynamics == 0 || c.dynamics == 1, "dynamics must be 0 (REF) or 1 (v4)");
    WaterworldWorld::ValidateConfig(c);
    if (IsV4(c)) WaterworldV4World::ValidateConfig(c);
  }
  static int NumAgents(const Config& c) { return c.n_pursuers; }
  static int ObsDim(const Config& c) {
    return IsV4(c) ? WaterworldV4World::ObsDim(c) : WaterworldWorld::ObsDim(c);
  }
  static void CheckInputs(const Config& c, const Inputs& in) { WaterworldWorld::CheckInputs(c, in); }
  static void CheckStepOut(const StepOut& out) {
    WaterworldWorld::CheckStepOut(out);
    RequireOutput(out.episode_wall_bounces, "episode_wall_bounces");
    RequireOutput(out.episode_obstacle_bounces, "episode_obstacle_bounces");
  }

  WaterworldAnyWorld(const Config& cfg, const RayFan& rays) : n_pursuers_(cfg.n_pursuers) {
    if (IsV4(cfg))
      v4_.emplace(cfg);
    else
      ref_.emplace(cfg, rays);
  }

  void Seed(uint64_t seed, uint64_t index) {
    if (v4_) v4_->Seed(seed, index);
    else ref_->Seed(seed, index);
  }
  void Reset(float* rows) {
    if (v4_) v4_->Reset(rows);
    else ref_->Reset(rows);
  }
  WaterworldOutcome Step(const Inputs& in, int env, float* rows) {
    if (!v4_) return ref_->Step(in, env, rows);
    const auto o = v4_->Step(in.actions + 2 * static_cast<size_t>(env) * n_pursuers_, rows);
    WaterworldOutcome outcome;
    outcome.terminated = o.terminated;
    outcome.truncated = o.truncated;
    outcome.food = o.food;
    outcome.poison = o.poison;
    return outcome;
  }
  const double* local_rewards() const { return v4_ ? v4_->local_rewards() : ref_->local_rewards(); }
  double global_reward() const { return v4_ ? v4_->global_reward() : ref_->global_reward(); }
  void WriteStep(int env, const WaterworldOutcome& outcome, const StepOut& out) const {
    out.food_caught[env] = outcome.food;
    out.poison_caught[env] = outcome.poison;
  }
  void WriteEpisode(int env, const StepOut& out) const {
    if (v4_) {
      out.episode_food[env] = v4_->episode_food();
      out.episode_poison[env] = v4_->episode_poison();
      out.episode_wall_bounces[env] = v4_->episode_wall_bounces();
      out.episode_obstacle_bounces[env] = v4_->episode_obstacle_bounces();
    } else {
      ref_->WriteEpisode(env, out);
      out.episode_wall_bounces[env] = 0;
      out.episode_obstacle_bounces[env] = 0;
    }
  }
  void GetState(MadrlWaterworldState* s) const {
    if (v4_) v4_->GetState(s);
    else ref_->GetState(s);
  }
  void SetState(const MadrlWaterworldState& s, float* rows) {
    if (v4_) v4_->SetState(s, rows);
    else ref_->SetState(s, rows);
  }

 private:
  size_t n_pursuers_;
  std::optional<WaterworldWorld> ref_;
  std::optional<WaterworldV4World> v4_;
};

}  // namespace
}  // namespace madrl

// The handle: config, ray tables, worlds, statistics and pool (common.hpp).  Never copied or
// moved: worlds hold references into it.
struct MadrlWaterworld : madrl::Batch<madrl::WaterworldAnyWorld> {
  using Batch::Batch;
};

MADRL_EXPORT int32_t madrl_waterworld_create(const MadrlWaterworldConfig* config,
                                             MadrlWaterworld** out) {
  return madrl::CreateBatch("madrl_waterworld_create", config, out);
}

MADRL_EXPORT int32_t madrl_waterworld_dims(const MadrlWaterworld* env, MadrlWaterworldDims* out) {
  return madrl::Guard("madrl_waterworld_dims", [&] {
    madrl::RequireHandle(env);
    madrl::RequireNotNull(out, "out");
    out->num_envs = env->num_envs();
    out->n_agents = env->n_agents();
    out->n_evaders = env->cfg().n_evaders;
    out->n_poison = env->cfg().n_poison;
    out->n_sensors = env->cfg().n_sensors;
    out->obs_dim = env->obs_dim();
  });
}

MADRL_EXPORT int32_t madrl_waterworld_reset(MadrlWaterworld* env, int32_t reseed, uint64_t seed,
                                            float* obs) {
  return madrl::ResetBatch("madrl_waterworld_reset", env, reseed, seed, obs);
}

MADRL_EXPORT int32_t madrl_waterworld_step(MadrlWaterworld* env, const float* actions,
                                           const MadrlWaterworldStepOut* out) {
  return madrl::Guard("madrl_waterworld_step", [&] {
    madrl::RequireHandle(env);
    const madrl::HandleClaim claim(env->busy());
    env->Step({actions}, out);
  });
}

MADRL_EXPORT int32_t madrl_waterworld_get_state(const MadrlWaterworld* env, int32_t env_index,
                                                MadrlWaterworldState* state) {
  return madrl::Guard("madrl_waterworld_get_state", [&] {
    madrl::RequireEnvIndex(env, env_index);
    madrl::RequireStateArrays(state);
    const madrl::HandleClaim claim(env->busy());
    env->RequireIntact();
    env->world(env_index).GetState(state);
  });
}

MADRL_EXPORT int32_t madrl_waterworld_set_state(MadrlWaterworld* env, int32_t env_index,
                                                const MadrlWaterworldState* state, float* obs) {
  return madrl::Guard("madrl_waterworld_set_state", [&] {
    madrl::RequireEnvIndex(env, env_index);
    madrl::RequireStateArrays(state);
    const madrl::HandleClaim claim(env->busy());
    env->SetState(env_index, *state, obs);
  });
}

MADRL_EXPORT void madrl_waterworld_destroy(MadrlWaterworld* env) {
  madrl::DestroyBatch(env);
}
