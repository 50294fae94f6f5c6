#include "bind_common.hpp"
#include "voxel.hpp"

namespace msotq {

void register_voxel(py::module_& m) {
  m.def(
      "voxel_downsample",
      [](const ArrayD& points, double voxel_m) {
        require_cols(points, 3, "voxel_downsample points");
        std::vector<double> out;
        {
          py::gil_scoped_release release;
          out = voxel_downsample(points.data(), points.shape(0), voxel_m);
        }
        return to_array(std::move(out), 3);
      },
      py::arg("points"), py::arg("voxel_m"),
      "Centroid of the points in each occupied voxel, in first-occurrence order.");
}

}  // namespace msotq
