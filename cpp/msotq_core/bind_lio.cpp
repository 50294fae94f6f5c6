#include "bind_common.hpp"
#include "ikdtree.hpp"
#include "lio.hpp"

namespace msotq {
namespace {

const double* optional_array(const py::object& o, py::ssize_t size, const char* what, ArrayD& keep) {
  if (o.is_none()) return nullptr;
  keep = ArrayD::ensure(o);
  if (!keep || keep.size() != size) {
    throw std::invalid_argument(std::string("point_to_plane_terms: ") + what + " has the wrong size");
  }
  return keep.data();
}

template <class T>
py::array_t<T> rows_array(std::vector<T>&& v, py::ssize_t n, py::ssize_t cols) {
  py::array_t<T> out = cols > 0 ? py::array_t<T>({n, cols}) : py::array_t<T>({n});
  std::copy(v.begin(), v.end(), out.mutable_data());
  return out;
}

}  // namespace

void register_lio(py::module_& m) {
  m.def(
      "point_to_plane_terms",
      [](const IkdTree& tree, const ArrayD& points, const ArrayD& R_world_body,
         const ArrayD& p_world_body, const py::object& R_body_lidar, const py::object& p_body_lidar,
         bool estimate_extrinsic, int n_neighbours, double max_neighbour_sq_dist_m2,
         double plane_threshold_m, double point_noise_m2, bool return_rows) {
        require_cols(points, 3, "point_to_plane_terms points");
        if (R_world_body.size() != 9) throw std::invalid_argument("point_to_plane_terms: R_world_body must be 3x3");
        if (p_world_body.size() != 3) throw std::invalid_argument("point_to_plane_terms: p_world_body must have 3 entries");
        ArrayD keep_R, keep_p;
        const double* R_bl = optional_array(R_body_lidar, 9, "R_body_lidar", keep_R);
        const double* p_bl = optional_array(p_body_lidar, 3, "p_body_lidar", keep_p);
        PlaneFitParams params{n_neighbours, max_neighbour_sq_dist_m2, plane_threshold_m, point_noise_m2};
        PlaneTerms t;
        {
          py::gil_scoped_release release;
          t = point_to_plane_terms(tree, points.data(), points.shape(0), R_world_body.data(),
                                   p_world_body.data(), R_bl, p_bl, estimate_extrinsic, params,
                                   return_rows);
        }
        const py::ssize_t dim = t.dim, n = points.shape(0);
        py::dict out;
        out["HtRinvH"] = rows_array(std::move(t.HtRinvH), dim, dim);
        out["HtRinvz"] = rows_array(std::move(t.HtRinvz), dim, 0);
        out["n_valid"] = t.n_valid;
        out["sum_sq_residual_m2"] = t.sum_sq_residual_m2;
        if (return_rows) {
          out["valid"] = rows_array(std::move(t.valid), n, 0).attr("astype")("bool");
          out["residual_m"] = rows_array(std::move(t.residual_m), n, 0);
          out["H"] = rows_array(std::move(t.H), n, dim);
          out["normal_world"] = rows_array(std::move(t.normal_world), n, 3);
        }
        return out;
      },
      py::arg("tree"), py::arg("points"), py::arg("R_world_body"), py::arg("p_world_body"),
      py::arg("R_body_lidar") = py::none(), py::arg("p_body_lidar") = py::none(),
      py::arg("estimate_extrinsic") = false, py::arg("n_neighbours") = 5,
      py::arg("max_neighbour_sq_dist_m2") = 5.0, py::arg("plane_threshold_m") = 0.1,
      py::arg("point_noise_m2") = 0.001, py::arg("return_rows") = false,
      "Point-to-plane residuals against the map and their normal equations (see lio.hpp).");
  m.def(
      "fit_plane_pca",
      [](const ArrayD& pts) {
        require_cols(pts, 3, "fit_plane_pca points");
        double nrm[3], d;
        if (!fit_plane_pca(pts.data(), static_cast<int>(pts.shape(0)), nrm, &d))
          throw std::invalid_argument("fit_plane_pca: needs at least 3 points");
        ArrayD normal({static_cast<py::ssize_t>(3)});
        std::copy(nrm, nrm + 3, normal.mutable_data());
        return py::make_tuple(normal, d);
      },
      py::arg("points"), "Plane n·x + d = 0 by PCA (unit n).");
}

}  // namespace msotq
