#include "ikdtree.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <mutex>
#include <stdexcept>
#include <string>
#include <unordered_map>
#include <utility>

namespace msotq {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

enum class Overlap { kNone, kAll, kPartial };

void set_empty_box(IkdTree::Node* n) {
  constexpr float inf = std::numeric_limits<float>::infinity();
  n->bmin = {inf, inf, inf};
  n->bmax = {-inf, -inf, -inf};
}

bool box_empty(const IkdTree::Node* n) { return n->bmin[0] > n->bmax[0]; }

// Boxes are stored in float, rounded outward, so they always contain their points: every
// pruning test stays conservative (exact results) at 24 bytes less per node.
float round_down(double v) {
  float f = static_cast<float>(v);
  if (static_cast<double>(f) > v) f = std::nextafter(f, -std::numeric_limits<float>::infinity());
  return f;
}

float round_up(double v) {
  float f = static_cast<float>(v);
  if (static_cast<double>(f) < v) f = std::nextafter(f, std::numeric_limits<float>::infinity());
  return f;
}

void set_point_box(IkdTree::Node* n, const Point3& p) {
  for (int a = 0; a < 3; ++a) {
    n->bmin[a] = round_down(p[a]);
    n->bmax[a] = round_up(p[a]);
  }
}

double dist_sq(const Point3& a, const Point3& b) {
  const double dx = a[0] - b[0], dy = a[1] - b[1], dz = a[2] - b[2];
  return dx * dx + dy * dy + dz * dz;
}

// Squared distance from q to the subtree's box of valid points (+inf when it has none).
double box_dist_sq(const Point3& q, const IkdTree::Node* n) {
  double s = 0.0;
  for (int a = 0; a < 3; ++a) {
    const double d = std::max({n->bmin[a] - q[a], 0.0, q[a] - n->bmax[a]});
    s += d * d;
  }
  return s;
}

// Points of the closed box [lo, hi].
struct ClosedBox {
  Point3 lo, hi;
  bool contains(const Point3& p) const {
    for (int a = 0; a < 3; ++a)
      if (p[a] < lo[a] || p[a] > hi[a]) return false;
    return true;
  }
  Overlap overlap(const IkdTree::Node* n) const {
    if (box_empty(n)) return Overlap::kNone;
    bool all = true;
    for (int a = 0; a < 3; ++a) {
      if (n->bmax[a] < lo[a] || n->bmin[a] > hi[a]) return Overlap::kNone;
      if (n->bmin[a] < lo[a] || n->bmax[a] > hi[a]) all = false;
    }
    return all ? Overlap::kAll : Overlap::kPartial;
  }
};

// Points outside the closed box [lo, hi].
struct OutsideBox {
  ClosedBox box;
  bool contains(const Point3& p) const { return !box.contains(p); }
  Overlap overlap(const IkdTree::Node* n) const {
    if (box_empty(n)) return Overlap::kNone;
    switch (box.overlap(n)) {
      case Overlap::kNone: return Overlap::kAll;
      case Overlap::kAll: return Overlap::kNone;
      default: return Overlap::kPartial;
    }
  }
};

using VoxelKey = std::array<std::int64_t, 3>;

// Division (not multiplication by the inverse) so that the key matches floor(p / res) in NumPy.
std::int64_t voxel_index(double x, double res) { return static_cast<std::int64_t>(std::floor(x / res)); }

// Points whose voxel key is `key`. floor is monotone, so a box whose corners share the key
// holds only such points and a box whose corners straddle it may hold some.
struct Voxel {
  VoxelKey key;
  double res;
  bool contains(const Point3& p) const {
    for (int a = 0; a < 3; ++a)
      if (voxel_index(p[a], res) != key[a]) return false;
    return true;
  }
  Overlap overlap(const IkdTree::Node* n) const {
    if (box_empty(n)) return Overlap::kNone;
    bool all = true;
    for (int a = 0; a < 3; ++a) {
      const std::int64_t k0 = voxel_index(n->bmin[a], res), k1 = voxel_index(n->bmax[a], res);
      if (k1 < key[a] || k0 > key[a]) return Overlap::kNone;
      if (k0 != key[a] || k1 != key[a]) all = false;
    }
    return all ? Overlap::kAll : Overlap::kPartial;
  }
};

struct VoxelKeyHash {
  std::size_t operator()(const VoxelKey& k) const {
    return static_cast<std::size_t>(k[0] * 73856093LL ^ k[1] * 19349669LL ^ k[2] * 83492791LL);
  }
};

// Morton (Z-order) code of a lattice cell, 21 bits per axis: sorting a batch by it makes
// consecutive queries and inserts walk the same tree paths, so they hit the cache. A scan's
// point order (ring by ring, or random after downsampling) is otherwise poor for a large map.
std::uint64_t spread_bits(std::uint64_t v) {
  v &= 0x1fffff;
  v = (v | v << 32) & 0x1f00000000ffffULL;
  v = (v | v << 16) & 0x1f0000ff0000ffULL;
  v = (v | v << 8) & 0x100f00f00f00f00fULL;
  v = (v | v << 4) & 0x10c30c30c30c30c3ULL;
  v = (v | v << 2) & 0x1249249249249249ULL;
  return v;
}

std::uint64_t morton(std::int64_t x, std::int64_t y, std::int64_t z) {
  // Offset so that negative cells sort before positive ones within 2^20 cells of the origin.
  const std::int64_t o = 1 << 20;
  return spread_bits(static_cast<std::uint64_t>(x + o)) | spread_bits(static_cast<std::uint64_t>(y + o)) << 1 |
         spread_bits(static_cast<std::uint64_t>(z + o)) << 2;
}

// Cells of this many map voxels group the batch; ~1 m at LIO resolutions.
constexpr double kOrderCellVoxels = 8.0;

void check_finite_point(const Point3& p, const char* what) {
  if (!std::isfinite(p[0]) || !std::isfinite(p[1]) || !std::isfinite(p[2]))
    throw std::invalid_argument(std::string(what) + ": coordinates must be finite");
}

void check_box(const Point3& lo, const Point3& hi, const char* what) {
  check_finite_point(lo, what);
  check_finite_point(hi, what);
  for (int a = 0; a < 3; ++a)
    if (lo[a] > hi[a])
      throw std::invalid_argument(std::string(what) + ": box min must be <= max on every axis");
}

Point3 row(const double* pts, std::int64_t i) { return {pts[3 * i], pts[3 * i + 1], pts[3 * i + 2]}; }

}  // namespace

IkdTree::IkdTree(double resolution_m, double alpha_bal, double alpha_del)
    : resolution_m_(resolution_m), alpha_bal_(alpha_bal), alpha_del_(alpha_del) {
  if (!(resolution_m > 0.0) || !std::isfinite(resolution_m))
    throw std::invalid_argument("IkdTree: resolution_m must be finite and > 0");
  if (!(alpha_bal > 0.5 && alpha_bal < 1.0))
    throw std::invalid_argument("IkdTree: alpha_bal must lie in (0.5, 1)");
  if (!(alpha_del > 0.0 && alpha_del < 1.0))
    throw std::invalid_argument("IkdTree: alpha_del must lie in (0, 1)");
}

IkdTree::Node* IkdTree::alloc(const Point3& p, int axis) {
  Node* n;
  if (!free_.empty()) {
    n = free_.back();
    free_.pop_back();
    *n = Node{};
  } else {
    pool_.emplace_back();
    n = &pool_.back();
  }
  n->p = p;
  set_point_box(n, p);
  n->axis = static_cast<std::uint8_t>(axis);
  return n;
}

void IkdTree::free_subtree(Node* n) {
  if (!n) return;
  free_subtree(n->left);
  free_subtree(n->right);
  free_.push_back(n);
}

void IkdTree::pushdown(Node* n) {
  if (!n->tree_deleted) return;
  for (Node* c : {n->left, n->right}) {
    if (!c || c->tree_deleted) continue;
    c->tree_deleted = true;
    c->deleted = true;
    c->invalid = c->size;
    set_empty_box(c);
  }
}

void IkdTree::pullup(Node* n) {
  n->size = 1;
  n->invalid = n->deleted ? 1 : 0;
  if (n->deleted) {
    set_empty_box(n);
  } else {
    set_point_box(n, n->p);
  }
  for (const Node* c : {n->left, n->right}) {
    if (!c) continue;
    n->size += c->size;
    n->invalid += c->invalid;
    for (int a = 0; a < 3; ++a) {
      n->bmin[a] = std::min(n->bmin[a], c->bmin[a]);
      n->bmax[a] = std::max(n->bmax[a], c->bmax[a]);
    }
  }
  n->tree_deleted = n->invalid == n->size;
}

bool IkdTree::needs_rebuild(std::int32_t size, std::int32_t invalid, std::int32_t max_child) const {
  if (size <= kMinCheckedSize) return false;
  if (invalid > alpha_del_ * size) return true;
  return max_child > alpha_bal_ * (size - 1);
}

bool IkdTree::needs_rebuild(const Node* n) const {
  const std::int32_t ls = n->left ? n->left->size : 0, rs = n->right ? n->right->size : 0;
  return needs_rebuild(n->size, n->invalid, std::max(ls, rs));
}

IkdTree::Node* IkdTree::build(std::vector<Point3>& pts, std::size_t begin, std::size_t end) {
  if (begin >= end) return nullptr;
  // Split on the axis of largest extent, as ikd-Tree does.
  Point3 lo = pts[begin], hi = pts[begin];
  for (std::size_t i = begin + 1; i < end; ++i)
    for (int a = 0; a < 3; ++a) {
      lo[a] = std::min(lo[a], pts[i][a]);
      hi[a] = std::max(hi[a], pts[i][a]);
    }
  int axis = 0;
  for (int a = 1; a < 3; ++a)
    if (hi[a] - lo[a] > hi[axis] - lo[axis]) axis = a;
  const std::size_t mid = begin + (end - begin) / 2;
  std::nth_element(pts.begin() + begin, pts.begin() + mid, pts.begin() + end,
                   [axis](const Point3& a, const Point3& b) { return a[axis] < b[axis]; });
  Node* n = alloc(pts[mid], axis);
  n->left = build(pts, begin, mid);
  n->right = build(pts, mid + 1, end);
  pullup(n);
  return n;
}

void IkdTree::rebuild(Node*& slot) {
  std::vector<Point3> pts;
  pts.reserve(static_cast<std::size_t>(slot->size - slot->invalid));
  // Collect the valid points; a tagged subtree holds none.
  std::vector<Node*> stack{slot};
  while (!stack.empty()) {
    Node* n = stack.back();
    stack.pop_back();
    if (n->tree_deleted) continue;
    if (!n->deleted) pts.push_back(n->p);
    if (n->left) stack.push_back(n->left);
    if (n->right) stack.push_back(n->right);
  }
  free_subtree(slot);
  ++rebuild_count_;
  rebuilt_points_ += static_cast<std::int64_t>(pts.size());
  slot = build(pts, 0, pts.size());
}

// Rebuilds run in two phases. Phase 1 (the insert or delete itself) marks, on the way back
// up, every node that breaks the criteria and which of its ancestors lie above a mark. Phase 2
// rebuilds only the topmost marked subtrees (a mark below a mark is pointless work) and then
// recounts their ancestors without re-checking them: a rebuild drops deleted nodes, and checking
// the ancestors at once would cascade rebuilds to the root after every large delete. They are
// checked by the next operation that passes through them.
void IkdTree::mark(Node* n) {
  n->pending = needs_rebuild(n);
  n->has_pending = false;
  for (const Node* c : {n->left, n->right})
    if (c && (c->pending || c->has_pending)) n->has_pending = true;
}

void IkdTree::run_rebuilds(Node*& slot) {
  Node* n = slot;
  if (!n) return;
  if (n->pending) {
    rebuild(slot);
    return;
  }
  if (!n->has_pending) return;
  run_rebuilds(n->left);
  run_rebuilds(n->right);
  n->has_pending = false;
  pullup(n);
}

void IkdTree::insert(Node*& slot, const Point3& p, int axis) {
  if (!slot) {
    slot = alloc(p, axis);
    return;
  }
  Node* n = slot;
  pushdown(n);
  Node*& child = p[n->axis] < n->p[n->axis] ? n->left : n->right;
  insert(child, p, (n->axis + 1) % 3);
  // Counts and box grow by the one new point: no need to read the sibling (a cache miss per
  // level on a large map). The sibling's size follows from the node's.
  const Node* c = child;
  ++n->size;
  for (int a = 0; a < 3; ++a) {
    n->bmin[a] = std::min(n->bmin[a], round_down(p[a]));
    n->bmax[a] = std::max(n->bmax[a], round_up(p[a]));
  }
  n->tree_deleted = false;
  n->has_pending = c->pending || c->has_pending;
  n->pending = needs_rebuild(n->size, n->invalid, std::max(c->size, n->size - 1 - c->size));
}

void IkdTree::insert_one(const Point3& p) {
  insert(root_, p, 0);
  run_rebuilds(root_);
  std::uint64_t code;
  if (!occupied_valid_) return;
  if (voxel_code(p, &code))
    occupied_.insert(code);
  else
    occupied_valid_ = false;
}

bool IkdTree::voxel_code(const Point3& p, std::uint64_t* code) const {
  constexpr std::int64_t half = std::int64_t{1} << 20;
  std::uint64_t c = 0;
  for (int a = 0; a < 3; ++a) {
    const std::int64_t k = voxel_index(p[a], resolution_m_) + half;
    if (k < 0 || k >= 2 * half) return false;
    c = (c << 21) | static_cast<std::uint64_t>(k);
  }
  *code = c;
  return true;
}

namespace {
void throw_out_of_range() {
  throw std::invalid_argument(
      "IkdTree.add_points_to_empty_voxels: a point lies over 2^20 voxels from the origin");
}
}  // namespace

void IkdTree::rebuild_occupancy() {
  occupied_.clear();
  if (root_) {
    occupied_.reserve(static_cast<std::size_t>(root_->size - root_->invalid));
    std::vector<const Node*> stack{root_};
    while (!stack.empty()) {
      const Node* n = stack.back();
      stack.pop_back();
      if (n->tree_deleted) continue;
      std::uint64_t code;
      if (!n->deleted) {
        if (!voxel_code(n->p, &code)) {
          occupied_.clear();
          throw_out_of_range();
        }
        occupied_.insert(code);
      }
      if (n->left) stack.push_back(n->left);
      if (n->right) stack.push_back(n->right);
    }
  }
  occupied_valid_ = true;
}

std::int64_t IkdTree::add_points_to_empty_voxels(const double* points, std::int64_t n) {
  if (n < 0) throw std::invalid_argument("IkdTree.add_points_to_empty_voxels: negative point count");
  for (std::int64_t i = 0; i < n; ++i) {
    const Point3 p = row(points, i);
    if (!std::isfinite(p[0]) || !std::isfinite(p[1]) || !std::isfinite(p[2]))
      throw std::invalid_argument("IkdTree.add_points_to_empty_voxels: non-finite point at row " + std::to_string(i));
  }
  std::unique_lock lock(mutex_);
  if (!occupied_valid_) rebuild_occupancy();
  const double res = resolution_m_;
  // Per new voxel, the batch's point nearest the centre (the first on ties).
  std::unordered_map<std::uint64_t, std::size_t> slot_of;
  struct Best { std::uint64_t code; Point3 p; double d; };
  std::vector<Best> best;
  for (std::int64_t i = 0; i < n; ++i) {
    const Point3 p = row(points, i);
    std::uint64_t code;
    if (!voxel_code(p, &code)) throw_out_of_range();
    if (occupied_.count(code)) continue;
    Point3 c;
    for (int a = 0; a < 3; ++a) c[a] = (static_cast<double>(voxel_index(p[a], res)) + 0.5) * res;
    const double d = dist_sq(p, c);
    auto [it, inserted] = slot_of.try_emplace(code, best.size());
    if (inserted) {
      best.push_back({code, p, d});
    } else if (d < best[it->second].d) {
      best[it->second].p = p;
      best[it->second].d = d;
    }
  }
  if (best.empty()) return 0;
  if (!root_) {
    std::vector<Point3> pts;
    pts.reserve(best.size());
    for (const Best& b : best) pts.push_back(b.p);
    root_ = build(pts, 0, pts.size());
    for (const Best& b : best) occupied_.insert(b.code);
    return static_cast<std::int64_t>(best.size());
  }
  // Inserting in Morton order keeps consecutive inserts on the same tree paths (cache).
  const double cell = kOrderCellVoxels * res;
  std::vector<std::pair<std::uint64_t, std::size_t>> order(best.size());
  for (std::size_t i = 0; i < best.size(); ++i) {
    const Point3& p = best[i].p;
    order[i] = {morton(static_cast<std::int64_t>(std::floor(p[0] / cell)),
                       static_cast<std::int64_t>(std::floor(p[1] / cell)),
                       static_cast<std::int64_t>(std::floor(p[2] / cell))),
                i};
  }
  std::sort(order.begin(), order.end());
  for (const auto& [c, i] : order) insert_one(best[i].p);
  return static_cast<std::int64_t>(best.size());
}

template <class Region>
std::int64_t IkdTree::remove(Node*& slot, const Region& region) {
  Node* n = slot;
  if (!n || n->tree_deleted) return 0;
  const Overlap o = region.overlap(n);
  if (o == Overlap::kNone) return 0;
  if (o == Overlap::kAll) {
    const std::int64_t removed = n->size - n->invalid;
    n->tree_deleted = true;
    n->deleted = true;
    n->invalid = n->size;
    set_empty_box(n);
    return removed;
  }
  pushdown(n);
  std::int64_t removed = 0;
  if (!n->deleted && region.contains(n->p)) {
    n->deleted = true;
    ++removed;
  }
  removed += remove(n->left, region);
  removed += remove(n->right, region);
  pullup(n);
  mark(n);
  return removed;
}

template <class Region>
std::int64_t IkdTree::remove_region(const Region& region) {
  const std::int64_t removed = remove(root_, region);
  if (removed > 0) occupied_valid_ = false;  // rebuilt on the next use
  run_rebuilds(root_);
  // A fully deleted root would otherwise stay as garbage below kMinCheckedSize.
  if (root_ && root_->invalid == root_->size) {
    free_subtree(root_);
    root_ = nullptr;
  }
  return removed;
}

// Moves the first valid point found in `region` to p. Searches prune by bounding boxes, never
// by split values, so a node's point may move (within its voxel); only the boxes above it change.
template <class Region>
bool IkdTree::replace_first(Node* n, const Region& region, const Point3& p) {
  if (!n || n->tree_deleted || region.overlap(n) == Overlap::kNone) return false;
  pushdown(n);
  bool done = false;
  if (!n->deleted && region.contains(n->p)) {
    n->p = p;
    done = true;
  }
  if (!done) done = replace_first(n->left, region, p);
  if (!done) done = replace_first(n->right, region, p);
  if (done) pullup(n);
  return done;
}

template <class Region>
void IkdTree::search(const Node* n, const Region& region, std::vector<const Node*>& out) const {
  if (!n || n->tree_deleted || region.overlap(n) == Overlap::kNone) return;
  if (!n->deleted && region.contains(n->p)) out.push_back(n);
  search(n->left, region, out);
  search(n->right, region, out);
}

std::int64_t IkdTree::add_downsampled(const double* points, std::int64_t n) {
  const double res = resolution_m_;
  auto key_of = [res](const Point3& p) {
    return VoxelKey{voxel_index(p[0], res), voxel_index(p[1], res), voxel_index(p[2], res)};
  };
  auto centre_dist_sq = [res](const Point3& p, const VoxelKey& k) {
    const Point3 c{(static_cast<double>(k[0]) + 0.5) * res, (static_cast<double>(k[1]) + 0.5) * res,
                   (static_cast<double>(k[2]) + 0.5) * res};
    return dist_sq(p, c);
  };
  // Reduce the batch first: per voxel, the point nearest the centre (first one on ties).
  std::unordered_map<VoxelKey, std::size_t, VoxelKeyHash> slot_of;
  slot_of.reserve(static_cast<std::size_t>(n));
  struct Best { VoxelKey key; Point3 p; double d; };
  std::vector<Best> best;
  for (std::int64_t i = 0; i < n; ++i) {
    const Point3 p = row(points, i);
    const VoxelKey k = key_of(p);
    const double d = centre_dist_sq(p, k);
    auto [it, inserted] = slot_of.try_emplace(k, best.size());
    if (inserted) {
      best.push_back({k, p, d});
    } else if (d < best[it->second].d) {
      best[it->second].p = p;
      best[it->second].d = d;
    }
  }
  {
    const double cell = kOrderCellVoxels;
    auto code = [cell](const VoxelKey& k) {
      return morton(static_cast<std::int64_t>(std::floor(k[0] / cell)),
                    static_cast<std::int64_t>(std::floor(k[1] / cell)),
                    static_cast<std::int64_t>(std::floor(k[2] / cell)));
    };
    std::vector<std::pair<std::uint64_t, std::size_t>> order(best.size());
    for (std::size_t i = 0; i < best.size(); ++i) order[i] = {code(best[i].key), i};
    std::sort(order.begin(), order.end());
    std::vector<Best> sorted;
    sorted.reserve(best.size());
    for (const auto& [c, i] : order) sorted.push_back(best[i]);
    best.swap(sorted);
  }
  std::vector<const Node*> found;
  std::int64_t added = 0;
  for (const Best& b : best) {
    const Voxel voxel{b.key, res};
    found.clear();
    search(root_, voxel, found);
    if (found.empty()) {
      insert_one(b.p);
      ++added;
      continue;
    }
    // Keep whichever is nearest the centre: the map's point (ties) or the new one.
    Point3 keep = found[0]->p;
    double keep_d = centre_dist_sq(keep, b.key);
    for (std::size_t j = 1; j < found.size(); ++j) {
      const double d = centre_dist_sq(found[j]->p, b.key);
      if (d < keep_d) {
        keep_d = d;
        keep = found[j]->p;
      }
    }
    const bool take_new = b.d < keep_d;
    if (found.size() == 1) {
      if (take_new) {
        replace_first(root_, voxel, b.p);
        ++added;
      }
    } else {
      // Several map points share the voxel only after inserts without downsampling; fold them.
      remove_region(voxel);
      insert_one(take_new ? b.p : keep);
      added += take_new ? 1 : 0;
    }
  }
  return added;
}

std::int64_t IkdTree::add_points(const double* points, std::int64_t n, bool downsample) {
  if (n < 0) throw std::invalid_argument("IkdTree.add_points: negative point count");
  for (std::int64_t i = 0; i < n; ++i) {
    const Point3 p = row(points, i);
    if (!std::isfinite(p[0]) || !std::isfinite(p[1]) || !std::isfinite(p[2]))
      throw std::invalid_argument("IkdTree.add_points: non-finite point at row " + std::to_string(i));
  }
  std::unique_lock lock(mutex_);
  if (!downsample) {
    if (!root_) {
      std::vector<Point3> pts(static_cast<std::size_t>(n));
      for (std::int64_t i = 0; i < n; ++i) pts[static_cast<std::size_t>(i)] = row(points, i);
      root_ = build(pts, 0, pts.size());
      occupied_valid_ = false;  // built without insert_one
    } else {
      for (std::int64_t i = 0; i < n; ++i) insert_one(row(points, i));
    }
    return n;
  }
  return add_downsampled(points, n);
}

std::int64_t IkdTree::delete_box(const Point3& lo, const Point3& hi) {
  check_box(lo, hi, "IkdTree.delete_box");
  std::unique_lock lock(mutex_);
  return remove_region(ClosedBox{lo, hi});
}

std::int64_t IkdTree::delete_outside_box(const Point3& lo, const Point3& hi) {
  check_box(lo, hi, "IkdTree.delete_outside_box");
  std::unique_lock lock(mutex_);
  return remove_region(OutsideBox{ClosedBox{lo, hi}});
}

namespace {

// The k best so far, ascending; k is small (5 for LIO), so a sorted array beats a heap.
struct KBest {
  int k;
  int count = 0;
  double* d;
  const IkdTree::Node** nodes;
  double bound = kInf;  // just above the largest squared distance accepted
  double worst() const { return count < k ? bound : d[count - 1]; }
  void offer(double dd, const IkdTree::Node* n) {
    if (dd >= worst()) return;
    int i = count < k ? count++ : k - 1;
    while (i > 0 && d[i - 1] > dd) {
      d[i] = d[i - 1];
      nodes[i] = nodes[i - 1];
      --i;
    }
    d[i] = dd;
    nodes[i] = n;
  }
};

// box_d: the squared distance from q to n's box, computed once by the caller.
void knn_rec(const IkdTree::Node* n, const Point3& q, KBest& best, double box_d) {
  if (box_d >= best.worst()) return;
  if (!n->deleted) best.offer(dist_sq(q, n->p), n);
  const IkdTree::Node* l = n->left;
  const IkdTree::Node* r = n->right;
  // An empty box (no valid points below) is +inf away.
  const double dl = l ? box_dist_sq(q, l) : kInf;
  const double dr = r ? box_dist_sq(q, r) : kInf;
  if (dl <= dr) {
    if (dl < best.worst()) knn_rec(l, q, best, dl);
    if (dr < best.worst()) knn_rec(r, q, best, dr);
  } else {
    if (dr < best.worst()) knn_rec(r, q, best, dr);
    if (dl < best.worst()) knn_rec(l, q, best, dl);
  }
}

void knn_root(const IkdTree::Node* root, const Point3& q, KBest& best) {
  if (root) knn_rec(root, q, best, box_dist_sq(q, root));
}

void radius_rec(const IkdTree::Node* n, const Point3& q, double r2,
                std::vector<std::pair<double, const IkdTree::Node*>>& out) {
  if (!n || n->invalid == n->size || box_dist_sq(q, n) > r2) return;
  if (!n->deleted) {
    const double d = dist_sq(q, n->p);
    if (d <= r2) out.emplace_back(d, n);
  }
  radius_rec(n->left, q, r2, out);
  radius_rec(n->right, q, r2, out);
}

}  // namespace

void IkdTree::knn_batch(const double* queries, std::int64_t m, int k, double* dist_sq_out,
                        double* out_points, double max_dist_sq, const double* max_dist_sq_each) const {
  if (k < 1) throw std::invalid_argument("IkdTree.knn: k must be >= 1");
  if (!(max_dist_sq >= 0.0)) throw std::invalid_argument("IkdTree.knn: max_dist_sq must be >= 0");
  const double bound = std::nextafter(max_dist_sq, kInf);
  if (m < 0) throw std::invalid_argument("IkdTree.knn: negative query count");
  for (std::int64_t i = 0; i < m; ++i) check_finite_point(row(queries, i), "IkdTree.knn queries");
  std::shared_lock lock(mutex_);
  std::vector<double> d(static_cast<std::size_t>(k));
  std::vector<const Node*> nodes(static_cast<std::size_t>(k));
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const double cell = kOrderCellVoxels * resolution_m_;
  std::vector<std::pair<std::uint64_t, std::int64_t>> order(static_cast<std::size_t>(m));
  for (std::int64_t i = 0; i < m; ++i) {
    const double* q = &queries[3 * i];
    order[static_cast<std::size_t>(i)] = {
        morton(static_cast<std::int64_t>(std::floor(q[0] / cell)), static_cast<std::int64_t>(std::floor(q[1] / cell)),
               static_cast<std::int64_t>(std::floor(q[2] / cell))),
        i};
  }
  std::sort(order.begin(), order.end());
  for (const auto& [code, i] : order) {
    const double b = max_dist_sq_each && max_dist_sq_each[i] < max_dist_sq
                         ? std::nextafter(std::max(max_dist_sq_each[i], 0.0), kInf)
                         : bound;
    KBest best{k, 0, d.data(), nodes.data(), b};
    knn_root(root_, row(queries, i), best);
    for (int j = 0; j < k; ++j) {
      const std::int64_t o = i * k + j;
      if (j < best.count) {
        dist_sq_out[o] = d[static_cast<std::size_t>(j)];
        for (int a = 0; a < 3; ++a) out_points[3 * o + a] = nodes[static_cast<std::size_t>(j)]->p[a];
      } else {
        dist_sq_out[o] = kInf;
        for (int a = 0; a < 3; ++a) out_points[3 * o + a] = nan;
      }
    }
  }
}

void IkdTree::radius_search(const Point3& q, double radius_m, std::vector<double>& dist_sq_out,
                            std::vector<double>& points_out) const {
  check_finite_point(q, "IkdTree.radius_search query");
  if (!(radius_m >= 0.0) || !std::isfinite(radius_m))
    throw std::invalid_argument("IkdTree.radius_search: radius_m must be finite and >= 0");
  std::vector<std::pair<double, const Node*>> found;
  {
    std::shared_lock lock(mutex_);
    radius_rec(root_, q, radius_m * radius_m, found);
    std::sort(found.begin(), found.end(),
              [](const auto& a, const auto& b) { return a.first < b.first; });
    dist_sq_out.clear();
    points_out.clear();
    for (const auto& [d, n] : found) {
      dist_sq_out.push_back(d);
      points_out.insert(points_out.end(), n->p.begin(), n->p.end());
    }
  }
}

std::vector<double> IkdTree::box_search(const Point3& lo, const Point3& hi) const {
  check_box(lo, hi, "IkdTree.box_search");
  std::shared_lock lock(mutex_);
  std::vector<const Node*> found;
  search(root_, ClosedBox{lo, hi}, found);
  std::vector<double> out;
  out.reserve(found.size() * 3);
  for (const Node* n : found) out.insert(out.end(), n->p.begin(), n->p.end());
  return out;
}

std::vector<double> IkdTree::points() const {
  std::shared_lock lock(mutex_);
  std::vector<double> out;
  if (!root_) return out;
  out.reserve(static_cast<std::size_t>(root_->size - root_->invalid) * 3);
  std::vector<const Node*> stack{root_};
  while (!stack.empty()) {
    const Node* n = stack.back();
    stack.pop_back();
    if (n->tree_deleted) continue;
    if (!n->deleted) out.insert(out.end(), n->p.begin(), n->p.end());
    if (n->left) stack.push_back(n->left);
    if (n->right) stack.push_back(n->right);
  }
  return out;
}

std::int64_t IkdTree::size() const {
  std::shared_lock lock(mutex_);
  return root_ ? root_->size : 0;
}

std::int64_t IkdTree::valid_size() const {
  std::shared_lock lock(mutex_);
  return root_ ? root_->size - root_->invalid : 0;
}

int IkdTree::depth() const {
  std::shared_lock lock(mutex_);
  int best = 0;
  std::vector<std::pair<const Node*, int>> stack;
  if (root_) stack.emplace_back(root_, 1);
  while (!stack.empty()) {
    auto [n, d] = stack.back();
    stack.pop_back();
    best = std::max(best, d);
    if (n->left) stack.emplace_back(n->left, d + 1);
    if (n->right) stack.emplace_back(n->right, d + 1);
  }
  return best;
}

std::int64_t IkdTree::rebuild_count() const {
  std::shared_lock lock(mutex_);
  return rebuild_count_;
}

std::int64_t IkdTree::rebuilt_points() const {
  std::shared_lock lock(mutex_);
  return rebuilt_points_;
}

}  // namespace msotq
