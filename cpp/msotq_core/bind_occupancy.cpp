#include <pybind11/stl.h>

#include "bind_common.hpp"
#include "occupancy.hpp"

namespace msotq {

void register_occupancy(py::module_& m) {
  m.def(
      "ray_cells",
      [](const ArrayD& points, const ArrayD& origin, double max_range_m, double resolution_m,
         const std::vector<std::int64_t>& key_lo, const std::vector<std::int64_t>& shape,
         double tolerance_m) {
        require_cols(points, 3, "ray_cells points");
        if (origin.ndim() != 1 || origin.shape(0) != 3)
          throw std::invalid_argument("ray_cells origin: expected a length-3 array");
        if (key_lo.size() != 3 || shape.size() != 3)
          throw std::invalid_argument("ray_cells: key_lo and shape must have 3 entries");
        CellBox box;
        box.resolution_m = resolution_m;
        for (int a = 0; a < 3; ++a) box.key_lo[a] = key_lo[a], box.shape[a] = shape[a];
        RayCells out;
        {
          py::gil_scoped_release release;
          out = ray_cells(box, points.data(), points.shape(0), origin.data(), max_range_m, tolerance_m);
        }
        auto to_np = [](const std::vector<std::int64_t>& v) {
          py::array_t<std::int64_t> arr(static_cast<py::ssize_t>(v.size()));
          std::copy(v.begin(), v.end(), arr.mutable_data());
          return arr;
        };
        return py::make_tuple(to_np(out.miss), to_np(out.hit), to_np(out.query));
      },
      py::arg("points"), py::arg("origin"), py::arg("max_range_m"), py::arg("resolution_m"),
      py::arg("key_lo"), py::arg("shape"), py::arg("tolerance_m"),
      "(miss, hit, query): flat indices into the cell box of the cells a ray insertion lowers once, "
      "raises once, or may change in a way only OctoMap can tell.");
}

}  // namespace msotq
