#include "bind_common.hpp"
#include "stereo_ba.hpp"

namespace msotq {
namespace {

using ArrayI = py::array_t<std::int64_t, py::array::c_style | py::array::forcecast>;

void require_shape(const py::array& a, std::initializer_list<py::ssize_t> shape, const char* what,
                   const char* expected) {
  bool ok = a.ndim() == static_cast<py::ssize_t>(shape.size());
  py::ssize_t d = 0;
  for (py::ssize_t s : shape) {
    ok = ok && (s < 0 || a.shape(d) == s);  // s < 0: any length
    ++d;
  }
  if (!ok) throw std::invalid_argument(std::string("stereo_window_ba: ") + what + ": expected a " + expected + " array");
}

}  // namespace

void register_stereo_ba(py::module_& m) {
  m.def(
      "stereo_window_ba",
      [](const ArrayD& poses, const ArrayD& points, const ArrayI& obs_index, const ArrayD& obs_px,
         const py::object& gyro_R_prev_cur, const py::object& gyro_sigma_rad, double fx, double fy, double cx,
         double cy, double baseline_m, double pixel_sigma_px, double huber_px, int max_iterations) {
        require_shape(poses, {-1, 4, 4}, "poses", "K x 4 x 4");
        const py::ssize_t K = poses.shape(0);
        require_cols(points, 3, "stereo_window_ba: points");
        require_shape(obs_index, {-1, 2}, "obs_index", "N x 2 (kf index, point index)");
        require_shape(obs_px, {obs_index.shape(0), 3}, "obs_px", "N x 3 (uL, uR, v; one row per obs_index row)");
        ArrayD R_keep, s_keep;
        const double* R_ties = nullptr;
        const double* s_ties = nullptr;
        if (!gyro_sigma_rad.is_none()) {
          s_keep = ArrayD::ensure(gyro_sigma_rad);
          if (!s_keep || s_keep.ndim() != 1 || s_keep.shape(0) != K - 1)
            throw std::invalid_argument("stereo_window_ba: gyro_sigma_rad: expected K - 1 entries");
          s_ties = s_keep.data();
        }
        if (!gyro_R_prev_cur.is_none()) {
          R_keep = ArrayD::ensure(gyro_R_prev_cur);
          if (!R_keep) throw std::invalid_argument("stereo_window_ba: gyro_R_prev_cur: expected a (K - 1) x 3 x 3 array");
          require_shape(R_keep, {K - 1, 3, 3}, "gyro_R_prev_cur", "(K - 1) x 3 x 3");
          R_ties = R_keep.data();
        }
        StereoBaParams params;
        params.fx = fx, params.fy = fy, params.cx = cx, params.cy = cy, params.baseline_m = baseline_m;
        params.pixel_sigma_px = pixel_sigma_px, params.huber_px = huber_px, params.max_iterations = max_iterations;
        StereoBaResult r;
        {
          py::gil_scoped_release release;
          r = stereo_window_ba(poses.data(), K, points.data(), points.shape(0), obs_index.data(), obs_px.data(),
                               obs_index.shape(0), R_ties, s_ties, params);
        }
        ArrayD poses_out({K, static_cast<py::ssize_t>(4), static_cast<py::ssize_t>(4)});
        std::copy(r.poses.begin(), r.poses.end(), poses_out.mutable_data());
        py::dict d;
        d["poses"] = poses_out;
        d["points"] = to_array(std::move(r.points), 3);
        d["ok"] = r.ok;
        d["initial_cost"] = r.initial_cost;
        d["cost"] = r.cost;
        d["iterations"] = r.iterations;
        return d;
      },
      py::arg("poses"), py::arg("points"), py::arg("obs_index"), py::arg("obs_px"),
      py::arg("gyro_R_prev_cur") = py::none(), py::arg("gyro_sigma_rad") = py::none(), py::arg("fx"),
      py::arg("fy"), py::arg("cx"), py::arg("cy"), py::arg("baseline_m"), py::arg("pixel_sigma_px"),
      py::arg("huber_px"), py::arg("max_iterations") = 5,
      "Local stereo bundle adjustment of a VO window, pose 0 fixed (see stereo_ba.hpp). Returns a dict: "
      "poses (K x 4 x 4), points (M x 3), ok, initial_cost, cost, iterations; the inputs where not ok.");
}

}  // namespace msotq
