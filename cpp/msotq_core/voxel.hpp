// Voxel-grid downsampling: one point per occupied voxel (the centroid of its points).
#pragma once
#include <cstdint>
#include <vector>

namespace msotq {

// points: row-major N x 3. Returns row-major M x 3 centroids, in order of first occurrence
// of each voxel, so the output is deterministic for a given input order.
std::vector<double> voxel_downsample(const double* points, std::int64_t n, double voxel_m);

}  // namespace msotq
