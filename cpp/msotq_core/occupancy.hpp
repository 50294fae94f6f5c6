// Which cells of a dense box an OctoMap ray insertion may change, so that the planner's
// dense cache of the OctoMap can be refreshed by querying only those cells.
#pragma once
#include <cstdint>
#include <vector>

namespace msotq {

// A box of whole OctoMap cells: cell (0, 0, 0) has integer key key_lo (key = floor(x / res),
// without OctoMap's 2^15 offset), and the box spans `shape` cells per axis.
struct CellBox {
  double resolution_m = 0.2;
  std::int64_t key_lo[3] = {0, 0, 0};
  std::int64_t shape[3] = {0, 0, 0};
};

// Throws std::invalid_argument unless the box is well formed.
void validate(const CellBox& box);

// What one OctoMap insertPointCloud(points, origin, max_range) does to the cells of a box,
// as far as can be told without OctoMap's own float arithmetic. Flat (row-major, x slowest)
// indices, sorted, unique and disjoint:
//   miss:  cells every reading of the rays crosses, with no ray ending in them: OctoMap
//          lowers their log-odds once (ray interiors and the origin cell);
//   hit:   end cells of rays within max_range, away from any cell face: raised once
//          (OctoMap prefers a hit where a cell is both);
//   query: the rest that might change: wherever a ray passes within `tolerance_m` of a cell
//          edge or face, or ends there, every cell around that point (OctoMap steps its rays
//          in float, so at a near-tie it may take either cell), and the end cells of rays
//          cut at max_range (when max_range > 0), which OctoMap may leave alone.
// Cells outside the box are left out; non-finite points are skipped.
struct RayCells {
  std::vector<std::int64_t> miss, hit, query;
};
RayCells ray_cells(const CellBox& box, const double* points, std::int64_t n_points, const double origin[3],
                   double max_range_m, double tolerance_m);

}  // namespace msotq
