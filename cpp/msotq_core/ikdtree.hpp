// Incremental k-d tree after ikd-Tree (Cai, Xu, Zhang: "ikd-Tree: An Incremental K-D Tree for
// Robotic Applications", 2021), the map of FAST-LIO2.
//
// - Insert with on-insert box downsampling: at most one point per voxel of the map resolution,
//   the one nearest the voxel centre.
// - Lazy deletion: a deleted flag per node, a "whole subtree deleted" tag pushed down on demand,
//   and per-subtree counts (size, invalid) and a bounding box of the valid points, so that a box
//   delete touches O(boundary) nodes and a search prunes deleted and far subtrees at once.
// - Scapegoat rebalancing: after every insert/delete, the topmost nodes on the touched paths
//   that break  max(|left|,|right|) <= alpha_bal * (size - 1)  or  invalid <= alpha_del * size
//   are rebuilt into balanced subtrees of their valid points (deleted points are dropped there).
// - A new point that wins its voxel replaces the map's point in place (same node, coordinates
//   moved within the voxel): the map content is ikd-Tree's, without a delete + insert.
//   The paper rebuilds subtrees above 1500 points on a second thread; this rebuild is
//   single-threaded (the machine this runs on has 2 shared cores, and a second writer would need
//   the operation log of the paper). Amortised cost is the same; the price is a latency spike
//   when a large subtree is rebuilt (measured in bench/ikd_scaling.py).
//
// Thread safety: queries take a shared lock, mutations an exclusive one.
#pragma once
#include <array>
#include <cstdint>
#include <deque>
#include <limits>
#include <shared_mutex>
#include <unordered_set>
#include <vector>

namespace msotq {

using Point3 = std::array<double, 3>;

class IkdTree {
 public:
  // Subtrees with at most this many nodes are never checked for balance (as ikd-Tree does);
  // it bounds the depth by log_{1/alpha_bal}(n / kMinCheckedSize) + kMinCheckedSize.
  static constexpr int kMinCheckedSize = 10;

  IkdTree(double resolution_m, double alpha_bal = 0.6, double alpha_del = 0.5);
  IkdTree(const IkdTree&) = delete;
  IkdTree& operator=(const IkdTree&) = delete;

  // points: row-major n x 3. With downsample, the batch is first reduced to the point nearest
  // each voxel centre, then each survivor replaces the map's point in its voxel only if it is
  // nearer the centre. Returns the number of given points now in the map (a replacement counts
  // as one; a point that lost to the map's point does not).
  std::int64_t add_points(const double* points, std::int64_t n, bool downsample);
  // Closed box [lo, hi]. Returns the number of valid points deleted.
  std::int64_t delete_box(const Point3& lo, const Point3& hi);
  // Deletes every point outside the closed box [lo, hi].
  std::int64_t delete_outside_box(const Point3& lo, const Point3& hi);

  // Inserts the points whose voxel holds no map point yet, one per voxel (the one nearest the
  // voxel centre); points in occupied voxels are skipped, as FAST-LIO2's map_incremental skips
  // them. A hash lookup per point instead of downsampled add_points' tree search: the set of
  // occupied voxels is kept beside the tree (built on first use, rebuilt after a delete).
  // Voxel indices must fit in 21 bits each (|coordinate| < 2^20 resolutions). Returns the
  // number inserted.
  std::int64_t add_points_to_empty_voxels(const double* points, std::int64_t n);

  // k nearest valid points of each of m queries, ascending. Missing neighbours (fewer than k
  // valid points within max_dist_sq, inclusive) get dist_sq = +inf and NaN coordinates.
  // max_dist_sq_each, if given, bounds each query on its own (m values; the smaller of the two
  // applies). dist_sq: m*k, out_points: m*k*3.
  void knn_batch(const double* queries, std::int64_t m, int k, double* dist_sq,
                 double* out_points,
                 double max_dist_sq = std::numeric_limits<double>::infinity(),
                 const double* max_dist_sq_each = nullptr) const;
  // Valid points within radius_m of q (dist_sq <= radius^2), ascending by distance.
  void radius_search(const Point3& q, double radius_m, std::vector<double>& dist_sq,
                     std::vector<double>& points) const;
  std::vector<double> box_search(const Point3& lo, const Point3& hi) const;
  std::vector<double> points() const;

  std::int64_t size() const;        // nodes in the tree, deleted ones included
  std::int64_t valid_size() const;  // valid (not deleted) points
  int depth() const;                // nodes on the longest root-leaf path (0 when empty)
  double resolution_m() const { return resolution_m_; }
  double alpha_bal() const { return alpha_bal_; }
  double alpha_del() const { return alpha_del_; }
  std::int64_t rebuild_count() const;     // subtree rebuilds so far
  std::int64_t rebuilt_points() const;    // points moved by those rebuilds

  // Public only so that the search helpers in ikdtree.cpp can read it; not part of the API.
  struct Node {
    Point3 p;
    // Bounding box of the subtree's valid points, rounded outward to float; empty: bmin > bmax.
    std::array<float, 3> bmin, bmax;
    Node* left = nullptr;
    Node* right = nullptr;
    std::int32_t size = 1;     // nodes in the subtree, deleted ones included
    std::int32_t invalid = 0;  // deleted nodes in the subtree
    std::uint8_t axis = 0;
    bool deleted = false;       // this node's point is deleted
    bool tree_deleted = false;  // every node below is deleted; children may not know yet
    bool pending = false;       // marked for rebuild by the current operation
    bool has_pending = false;   // a node below is marked
  };

 private:
  Node* alloc(const Point3& p, int axis);
  void free_subtree(Node* n);
  void pushdown(Node* n);
  void pullup(Node* n);
  bool needs_rebuild(const Node* n) const;
  bool needs_rebuild(std::int32_t size, std::int32_t invalid, std::int32_t max_child) const;
  void rebuild(Node*& slot);
  Node* build(std::vector<Point3>& pts, std::size_t begin, std::size_t end);
  void mark(Node* n);
  void run_rebuilds(Node*& slot);
  template <class Region>
  bool replace_first(Node* n, const Region& region, const Point3& p);
  void insert(Node*& slot, const Point3& p, int axis);
  void insert_one(const Point3& p);
  template <class Region>
  std::int64_t remove(Node*& slot, const Region& region);
  template <class Region>
  std::int64_t remove_region(const Region& region);
  template <class Region>
  void search(const Node* n, const Region& region, std::vector<const Node*>& out) const;
  std::int64_t add_downsampled(const double* points, std::int64_t n);
  bool voxel_code(const Point3& p, std::uint64_t* code) const;  // false: out of the 21-bit range
  void rebuild_occupancy();

  double resolution_m_;
  double alpha_bal_;
  double alpha_del_;
  Node* root_ = nullptr;
  std::deque<Node> pool_;  // stable addresses; freed nodes are reused
  std::vector<Node*> free_;
  std::int64_t rebuild_count_ = 0;
  std::int64_t rebuilt_points_ = 0;
  std::unordered_set<std::uint64_t> occupied_;  // voxel codes holding a valid point, if valid
  bool occupied_valid_ = false;
  mutable std::shared_mutex mutex_;
};

}  // namespace msotq
