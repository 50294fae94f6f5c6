#include "bind_common.hpp"
#include "pinhole.hpp"

namespace msotq {

void register_pinhole(py::module_& m) {
  m.def(
      "cast_pinhole",
      [](const ArrayD& tris_w, const ArrayD& R_world_cam, const ArrayD& origin_w, double fx, double fy, double cx,
         double cy, int width, int height, double near_m, double far_m) {
        if (tris_w.ndim() != 3 || tris_w.shape(1) != 3 || tris_w.shape(2) != 3) {
          throw std::invalid_argument("cast_pinhole tris_w: expected a T x 3 x 3 array");
        }
        if (R_world_cam.ndim() != 2 || R_world_cam.shape(0) != 3 || R_world_cam.shape(1) != 3) {
          throw std::invalid_argument("cast_pinhole R_world_cam: expected a 3 x 3 array");
        }
        if (origin_w.size() != 3) throw std::invalid_argument("cast_pinhole origin_w: expected 3 values");
        PinholeHits h;
        {
          py::gil_scoped_release release;
          h = cast_pinhole(tris_w.data(), tris_w.shape(0), R_world_cam.data(), origin_w.data(), fx, fy, cx, cy,
                           width, height, near_m, far_m);
        }
        const py::ssize_t n = static_cast<py::ssize_t>(h.tri.size());
        py::array_t<double> range(n);
        py::array_t<std::int64_t> tri(n);
        py::array_t<float> u(n), v(n);
        std::copy(h.range_m.begin(), h.range_m.end(), range.mutable_data());
        std::copy(h.tri.begin(), h.tri.end(), tri.mutable_data());
        std::copy(h.u.begin(), h.u.end(), u.mutable_data());
        std::copy(h.v.begin(), h.v.end(), v.mutable_data());
        return py::make_tuple(range, tri, u, v);
      },
      py::arg("tris_w"), py::arg("R_world_cam"), py::arg("origin_w"), py::arg("fx"), py::arg("fy"), py::arg("cx"),
      py::arg("cy"), py::arg("width"), py::arg("height"), py::arg("near_m"), py::arg("far_m"),
      "One ray per pixel of a pinhole camera onto triangles: (range m, +inf none; triangle, -1 none; u; v), "
      "row-major H*W, every face counted, hits within [near_m, far_m] of the origin.");
}

}  // namespace msotq
