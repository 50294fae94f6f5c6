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


ArrayD vec_array(const double* v, py::ssize_t n) {
  ArrayD out({n});
  std::copy(v, v + n, out.mutable_data());
  return out;
}

ArrayD mat_array(const double* v, py::ssize_t rows, py::ssize_t cols) {
  ArrayD out({rows, cols});
  std::copy(v, v + rows * cols, out.mutable_data());
  return out;
}

const double* sized(const ArrayD& a, py::ssize_t size, const char* fn, const char* what) {
  if (a.size() != size)
    throw std::invalid_argument(std::string(fn) + ": " + what + " must have " + std::to_string(size) + " entries");
  return a.data();
}

void copy3(const ArrayD& a, double* out, const char* fn, const char* what) {
  const double* d = sized(a, 3, fn, what);
  std::copy(d, d + 3, out);
}

PropagationTrace trace_from(const ArrayD& t_s, const ArrayD& R, const ArrayD& p, const ArrayD& v,
                            const ArrayD& omega, const ArrayD& acc) {
  const py::ssize_t m = t_s.size();
  const char* fn = "deskew_to_end";
  PropagationTrace tr;
  tr.t_s.assign(t_s.data(), t_s.data() + m);
  const double* d = sized(R, 9 * m, fn, "trace R");
  tr.R.assign(d, d + 9 * m);
  d = sized(p, 3 * m, fn, "trace p");
  tr.p.assign(d, d + 3 * m);
  d = sized(v, 3 * m, fn, "trace v");
  tr.v.assign(d, d + 3 * m);
  d = sized(omega, 3 * m, fn, "trace omega_imu");
  tr.omega_imu.assign(d, d + 3 * m);
  d = sized(acc, 3 * m, fn, "trace acc_world");
  tr.acc_world.assign(d, d + 3 * m);
  return tr;
}

}  // namespace

void register_lio(py::module_& m) {
  m.def(
      "point_to_plane_terms",
      [](const IkdTree& tree, const ArrayD& points, const ArrayD& R_world_body,
         const ArrayD& p_world_body, const py::object& R_body_lidar, const py::object& p_body_lidar,
         bool estimate_extrinsic, int n_neighbours, double max_neighbour_sq_dist_m2,
         double plane_threshold_m, double point_noise_m2, bool return_rows, double max_correspondence_m,
         double kernel_scale_m) {
        require_cols(points, 3, "point_to_plane_terms points");
        if (R_world_body.size() != 9) throw std::invalid_argument("point_to_plane_terms: R_world_body must be 3x3");
        if (p_world_body.size() != 3) throw std::invalid_argument("point_to_plane_terms: p_world_body must have 3 entries");
        ArrayD keep_R, keep_p;
        const double* R_bl = optional_array(R_body_lidar, 9, "R_body_lidar", keep_R);
        const double* p_bl = optional_array(p_body_lidar, 3, "p_body_lidar", keep_p);
        PlaneFitParams params{n_neighbours, max_neighbour_sq_dist_m2, plane_threshold_m, point_noise_m2,
                              max_correspondence_m, kernel_scale_m};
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
      py::arg("max_correspondence_m") = 0.0, py::arg("kernel_scale_m") = 0.0,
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
  m.def(
      "lio_preprocess",
      [](const ArrayD& points, const ArrayD& offsets, double stamp_s, int decimation, double min_range_m,
         double max_range_m, const ArrayD& R_body_lidar, const ArrayD& p_body_lidar) {
        require_cols(points, 3, "lio_preprocess points");
        if (offsets.size() != points.shape(0))
          throw std::invalid_argument("lio_preprocess: one time offset per point expected");
        const double* R = sized(R_body_lidar, 9, "lio_preprocess", "R_body_lidar");
        const double* p = sized(p_body_lidar, 3, "lio_preprocess", "p_body_lidar");
        Preprocessed out;
        {
          py::gil_scoped_release release;
          out = preprocess_scan(points.data(), offsets.data(), points.shape(0), stamp_s, decimation, min_range_m,
                                max_range_m, R, p);
        }
        const py::ssize_t n = static_cast<py::ssize_t>(out.times_s.size());
        return py::make_tuple(to_array(std::move(out.points), 3), vec_array(out.times_s.data(), n), out.n_nonfinite);
      },
      py::arg("points"), py::arg("offsets_s"), py::arg("stamp_s"), py::arg("decimation"), py::arg("min_range_m"),
      py::arg("max_range_m"), py::arg("R_body_lidar"), py::arg("p_body_lidar"),
      "Finite, decimated, in-range points in the body frame and their absolute times (see lio.hpp).");
  m.def(
      "imu_propagate",
      [](const ArrayD& R, const ArrayD& p, const ArrayD& v, const ArrayD& bg, const ArrayD& ba, const ArrayD& g,
         const ArrayD& P, double t0_s, double t1_s, const ArrayD& last_gyro, const ArrayD& last_acc,
         const ArrayD& stamps_s, const ArrayD& gyro, const ArrayD& acc, double acc_cov, double gyr_cov,
         double bias_acc_cov, double bias_gyr_cov, double max_gap_s, double cov_step_s) {
        const char* fn = "imu_propagate";
        NavState x;
        std::copy(sized(R, 9, fn, "R"), sized(R, 9, fn, "R") + 9, x.R);
        copy3(p, x.p, fn, "p");
        copy3(v, x.v, fn, "v");
        copy3(bg, x.bg, fn, "bg");
        copy3(ba, x.ba, fn, "ba");
        copy3(g, x.g, fn, "g");
        const double* Pd = sized(P, 18 * 18, fn, "P");
        const double* lg = sized(last_gyro, 3, fn, "last_gyro");
        const double* la = sized(last_acc, 3, fn, "last_acc");
        const py::ssize_t n = stamps_s.size();
        const double* gd = sized(gyro, 3 * n, fn, "gyro (N x 3)");
        const double* ad = sized(acc, 3 * n, fn, "accel (N x 3)");
        const ImuNoise noise{acc_cov, gyr_cov, bias_acc_cov, bias_gyr_cov};
        Propagation out;
        {
          py::gil_scoped_release release;
          out = imu_propagate(x, Pd, t0_s, t1_s, lg, la, stamps_s.data(), gd, ad, n, noise, max_gap_s, cov_step_s);
        }
        const PropagationTrace& tr = out.trace;
        const py::ssize_t mseg = static_cast<py::ssize_t>(tr.size());
        ArrayD Rt({mseg, static_cast<py::ssize_t>(3), static_cast<py::ssize_t>(3)});
        std::copy(tr.R.begin(), tr.R.end(), Rt.mutable_data());
        py::dict d;
        d["R"] = mat_array(out.x.R, 3, 3);
        d["p"] = vec_array(out.x.p, 3);
        d["v"] = vec_array(out.x.v, 3);
        d["bg"] = vec_array(out.x.bg, 3);
        d["ba"] = vec_array(out.x.ba, 3);
        d["g"] = vec_array(out.x.g, 3);
        d["P"] = mat_array(out.P.data(), 18, 18);
        d["n_gaps"] = out.n_gaps;
        d["trace"] = py::make_tuple(vec_array(tr.t_s.data(), mseg), Rt, mat_array(tr.p.data(), mseg, 3),
                                    mat_array(tr.v.data(), mseg, 3), mat_array(tr.omega_imu.data(), mseg, 3),
                                    mat_array(tr.acc_world.data(), mseg, 3));
        return d;
      },
      py::arg("R"), py::arg("p"), py::arg("v"), py::arg("bg"), py::arg("ba"), py::arg("g"), py::arg("P"),
      py::arg("t0_s"), py::arg("t1_s"), py::arg("last_gyro"), py::arg("last_acc"), py::arg("stamps_s"),
      py::arg("gyro"), py::arg("accel"), py::arg("acc_cov"), py::arg("gyr_cov"), py::arg("bias_acc_cov"),
      py::arg("bias_gyr_cov"), py::arg("max_gap_s"), py::arg("cov_step_s"),
      "IMU forward propagation with covariance (see lio.hpp).");
  m.def(
      "deskew_to_end",
      [](const ArrayD& points, const ArrayD& times_s, const ArrayD& t_s, const ArrayD& R, const ArrayD& p,
         const ArrayD& v, const ArrayD& omega, const ArrayD& acc, const ArrayD& R_end, const ArrayD& p_end) {
        require_cols(points, 3, "deskew_to_end points");
        if (times_s.size() != points.shape(0)) throw std::invalid_argument("deskew_to_end: one time per point expected");
        const PropagationTrace tr = trace_from(t_s, R, p, v, omega, acc);
        const double* Re = sized(R_end, 9, "deskew_to_end", "R_end");
        const double* pe = sized(p_end, 3, "deskew_to_end", "p_end");
        std::vector<double> out;
        {
          py::gil_scoped_release release;
          out = deskew_to_end(points.data(), times_s.data(), points.shape(0), tr, Re, pe);
        }
        return to_array(std::move(out), 3);
      },
      py::arg("points"), py::arg("times_s"), py::arg("t_s"), py::arg("R"), py::arg("p"), py::arg("v"),
      py::arg("omega_imu"), py::arg("acc_world"), py::arg("R_end"), py::arg("p_end"),
      "Backward propagation of each point to the end pose (see lio.hpp).");
  m.def(
      "iekf_update",
      [](const IkdTree& tree, const ArrayD& points, const ArrayD& R0, const ArrayD& p0, const ArrayD& extra0,
         const ArrayD& P0, int n_neighbours, double max_neighbour_sq_dist_m2, double plane_threshold_m,
         double point_noise_m2, int max_iterations, double convergence_threshold, std::int64_t min_points,
         double reuse_radius_m, double max_correspondence_m, double kernel_scale_m) {
        const char* fn = "iekf_update";
        require_cols(points, 3, "iekf_update points");
        const py::ssize_t n_extra = extra0.size();
        if (n_extra != 0 && n_extra != 12) throw std::invalid_argument("iekf_update: extra0 must have 0 or 12 entries");
        const int dim = static_cast<int>(6 + n_extra);
        const double* Rd = sized(R0, 9, fn, "R0");
        const double* pd = sized(p0, 3, fn, "p0");
        const double* Pd = sized(P0, dim * dim, fn, "P0 (dim x dim)");
        IekfParams params;
        params.plane = PlaneFitParams{n_neighbours, max_neighbour_sq_dist_m2, plane_threshold_m, point_noise_m2,
                                      max_correspondence_m, kernel_scale_m};
        params.max_iterations = max_iterations;
        params.convergence_threshold = convergence_threshold;
        params.min_points = min_points;
        params.reuse_radius_m = reuse_radius_m;
        IekfResult r;
        {
          py::gil_scoped_release release;
          r = iekf_update(tree, points.data(), points.shape(0), Rd, pd, extra0.data(), dim, Pd, params);
        }
        py::dict d;
        d["R"] = mat_array(r.R, 3, 3);
        d["p"] = vec_array(r.p, 3);
        d["extra"] = vec_array(r.extra.data(), static_cast<py::ssize_t>(r.extra.size()));
        d["P"] = mat_array(r.P.data(), dim, dim);
        d["information"] = mat_array(r.info.data(), 6, 6);
        d["iterations"] = r.iterations;
        d["n_valid"] = r.n_valid;
        d["sum_sq_residual_m2"] = r.sum_sq_residual_m2;
        d["n_searched"] = r.n_searched;
        d["converged"] = r.converged;
        d["degenerate"] = r.degenerate;
        return d;
      },
      py::arg("tree"), py::arg("points"), py::arg("R0"), py::arg("p0"), py::arg("extra0"), py::arg("P0"),
      py::arg("n_neighbours") = 5, py::arg("max_neighbour_sq_dist_m2") = 5.0, py::arg("plane_threshold_m") = 0.1,
      py::arg("point_noise_m2") = 0.001, py::arg("max_iterations") = 4, py::arg("convergence_threshold") = 0.001,
      py::arg("min_points") = 20, py::arg("reuse_radius_m") = 0.0, py::arg("max_correspondence_m") = 0.0,
      py::arg("kernel_scale_m") = 0.0, "FAST-LIO2's iterated update, all iterations in one call (see lio.hpp).");
  m.def(
      "exp_so3",
      [](const ArrayD& w) {
        double R[9];
        exp_so3(sized(w, 3, "exp_so3", "w"), R);
        return mat_array(R, 3, 3);
      },
      py::arg("w"));
  m.def(
      "log_so3",
      [](const ArrayD& R) {
        const double* Rd = sized(R, 9, "log_so3", "R");
        double w[3];
        log_so3(Rd, w);
        return vec_array(w, 3);
      },
      py::arg("R"));
}

}  // namespace msotq
