#include <pybind11/functional.h>
#include <pybind11/stl.h>

#include <string>

#include "bind_common.hpp"
#include "trot.hpp"

namespace msotq {
namespace {

double get_d(const py::dict& d, const char* key) {
  if (!d.contains(key)) throw std::invalid_argument(std::string("TrotController params: missing ") + key);
  return d[key].cast<double>();
}

template <std::size_t N>
std::array<double, N> get_arr(const py::dict& d, const char* key) {
  if (!d.contains(key)) throw std::invalid_argument(std::string("TrotController params: missing ") + key);
  auto v = d[key].cast<std::vector<double>>();
  if (v.size() != N)
    throw std::invalid_argument(std::string("TrotController params: ") + key + " needs " + std::to_string(N) +
                                " values");
  std::array<double, N> out{};
  std::copy(v.begin(), v.end(), out.begin());
  return out;
}

std::array<std::array<double, 3>, 4> get_rows(const py::dict& d, const char* key) {
  const auto flat = get_arr<12>(d, key);
  std::array<std::array<double, 3>, 4> out{};
  for (int i = 0; i < 12; ++i) out[i / 3][i % 3] = flat[i];
  return out;
}

TrotParams params_from(const py::dict& d) {
  TrotParams p;
#define MSOTQ_D(name) p.name = get_d(d, #name)
  MSOTQ_D(cycle_s); MSOTQ_D(duty_factor); MSOTQ_D(swing_height_m); MSOTQ_D(body_height_m);
  MSOTQ_D(raibert_gain_s); MSOTQ_D(max_foothold_offset_m); MSOTQ_D(fast_from_mps); MSOTQ_D(fast_reach_growth_s);
  MSOTQ_D(fast_blend_mps); MSOTQ_D(fast_cycle_s); MSOTQ_D(fast_odometry_skip);
  MSOTQ_D(kp_stance); MSOTQ_D(kd_stance); MSOTQ_D(kp_swing); MSOTQ_D(kd_swing);
  MSOTQ_D(body_mass_kg); MSOTQ_D(height_kp); MSOTQ_D(height_kd); MSOTQ_D(attitude_kp); MSOTQ_D(attitude_kd);
  MSOTQ_D(velocity_kp); MSOTQ_D(tracking_kp); MSOTQ_D(tracking_ki_per_s);
  MSOTQ_D(mahony_kp); MSOTQ_D(mahony_ki); MSOTQ_D(velocity_time_constant_s);
  MSOTQ_D(accel_v); MSOTQ_D(accel_v_up); MSOTQ_D(accel_s); MSOTQ_D(accel_omega);
  MSOTQ_D(s_max); MSOTQ_D(lateral_cap_from_v); MSOTQ_D(lateral_cap_slope); MSOTQ_D(lateral_cap_min); MSOTQ_D(max_tilt_rad); MSOTQ_D(min_height_m);
  MSOTQ_D(thigh_m); MSOTQ_D(calf_m); MSOTQ_D(r2_lo); MSOTQ_D(r2_hi);
  MSOTQ_D(settle_s); MSOTQ_D(startup_settle_s); MSOTQ_D(stand_up_rate_mps); MSOTQ_D(foot_radius_m); MSOTQ_D(gravity_mps2);
#undef MSOTQ_D
  p.nominal = get_rows(d, "nominal");
  p.hip = get_rows(d, "hip");
  p.y_off = get_arr<4>(d, "y_off");
  p.q_lo = get_arr<12>(d, "q_lo");
  p.q_hi = get_arr<12>(d, "q_hi");
  p.tau_lim = get_arr<12>(d, "tau_lim");
  return p;
}

const double* vec_of(const ArrayD& a, py::ssize_t n, const char* what) {
  if (a.ndim() != 1 || a.shape(0) != n)
    throw std::invalid_argument(std::string("TrotController.step ") + what + ": expected " + std::to_string(n) +
                                " values");
  return a.data();
}

py::tuple rows3(const std::array<std::array<double, 3>, 3>& m) {
  return py::make_tuple(py::make_tuple(m[0][0], m[0][1], m[0][2]), py::make_tuple(m[1][0], m[1][1], m[1][2]),
                        py::make_tuple(m[2][0], m[2][1], m[2][2]));
}

template <std::size_t N>
py::list list_of(const std::array<double, N>& a) {
  py::list l;
  for (double v : a) l.append(v);
  return l;
}

py::list rows_of(const std::array<std::array<double, 3>, 4>& m) {
  py::list l;
  for (const auto& r : m) l.append(list_of(r));
  return l;
}

template <std::size_t N>
std::array<double, N> arr_of(const py::handle& h) {
  auto v = h.cast<std::vector<double>>();
  if (v.size() != N) throw std::invalid_argument("TrotController.set_state: wrong length");
  std::array<double, N> out{};
  std::copy(v.begin(), v.end(), out.begin());
  return out;
}

std::array<std::array<double, 3>, 4> rows_from(const py::handle& h) {
  auto v = h.cast<std::vector<std::vector<double>>>();
  if (v.size() != 4) throw std::invalid_argument("TrotController.set_state: expected 4 rows");
  std::array<std::array<double, 3>, 4> out{};
  for (int i = 0; i < 4; ++i) {
    if (v[i].size() != 3) throw std::invalid_argument("TrotController.set_state: expected rows of 3");
    std::copy(v[i].begin(), v[i].end(), out[i].begin());
  }
  return out;
}

}  // namespace

void register_trot(py::module_& m) {
  py::class_<TrotController>(m, "TrotController")
      .def(py::init([](const py::dict& params, py::function distribute) {
             TrotDistribute fn = [distribute](const std::vector<std::array<double, 3>>& cols,
                                               const std::array<double, 3>& wrench) {
               py::list c;
               for (const auto& col : cols) c.append(py::make_tuple(col[0], col[1], col[2]));
               return distribute(c, py::make_tuple(wrench[0], wrench[1], wrench[2])).cast<std::vector<double>>();
             };
             return TrotController(params_from(params), fn);
           }),
           py::arg("params"), py::arg("distribute"))
      .def(
          "step",
          [](TrotController& c, double t_s, const ArrayD& q, const ArrayD& qd, py::object imu_stamp_s,
             py::object gyro, py::object accel) -> py::tuple {
            const double* qp = vec_of(q, 12, "q");
            const double* qdp = vec_of(qd, 12, "qd");
            const bool has_imu = !imu_stamp_s.is_none();
            ArrayD g, a;
            const double *gp = nullptr, *ap = nullptr;
            double stamp = 0.0;
            if (has_imu) {
              stamp = imu_stamp_s.cast<double>();
              g = gyro.cast<ArrayD>();
              a = accel.cast<ArrayD>();
              gp = vec_of(g, 3, "gyro");
              ap = vec_of(a, 3, "accel");
            }
            TrotOutput out;
            const int flags = c.step(t_s, qp, qdp, has_imu, stamp, gp, ap, out);
            if (!(flags & kTrotCommand)) return py::make_tuple(flags, py::none());
            ArrayD arr({5, 12});
            double* d = arr.mutable_data();
            std::copy(out.tau.begin(), out.tau.end(), d);
            std::copy(out.q_des.begin(), out.q_des.end(), d + 12);
            std::copy(out.kp.begin(), out.kp.end(), d + 24);
            std::copy(out.kd.begin(), out.kd.end(), d + 36);
            std::copy(out.ff.begin(), out.ff.end(), d + 48);
            return py::make_tuple(flags, arr);
          },
          py::arg("t_s"), py::arg("q"), py::arg("qd"), py::arg("imu_stamp_s"), py::arg("gyro"), py::arg("accel"),
          "One control tick -> (flags, (5, 12) rows tau, q_des, kp, kd, ff, or None).")
      .def("set_target",
           [](TrotController& c, double v, double s, double w) { c.state.cmd_target = {v, s, w}; })
      .def_property_readonly("command",
                             [](const TrotController& c) {
                               return py::make_tuple(c.state.cmd[0], c.state.cmd[1], c.state.cmd[2]);
                             })
      .def_property_readonly("mode", [](const TrotController& c) { return static_cast<int>(c.state.mode); })
      .def_property_readonly("attitude_initialised",
                             [](const TrotController& c) { return c.state.attitude_initialised; })
      .def("init_attitude", [](TrotController& c, const std::array<double, 4>& q) { c.init_attitude(q); })
      .def("body",
           [](const TrotController& c) {
             const TrotBody& b = c.body;
             py::list feet, jac;
             for (const auto& f : b.feet) feet.append(py::make_tuple(f[0], f[1], f[2]));
             for (const auto& J : b.jac) jac.append(rows3(J));
             return py::make_tuple(b.roll, b.pitch, b.yaw, py::make_tuple(b.omega[0], b.omega[1], b.omega[2]),
                                   py::make_tuple(b.v_level[0], b.v_level[1], b.v_level[2]), b.height_m,
                                   rows3(b.R), py::tuple(feet), py::tuple(jac));
           },
           "The last tick's BodyState fields (roll, pitch, yaw, omega, v_level, height, R, feet, jacobians).")
      .def("get_state",
           [](const TrotController& c) {
             const TrotState& s = c.state;
             py::dict d;
             d["quat"] = list_of(s.quat);
             d["bias"] = list_of(s.bias);
             d["omega"] = list_of(s.omega);
             d["attitude_initialised"] = s.attitude_initialised;
             d["v"] = list_of(s.v);
             d["accel"] = list_of(s.accel);
             d["height_m"] = s.height_m;
             d["last_imu_stamp_s"] = s.has_imu_stamp ? py::object(py::float_(s.last_imu_stamp_s)) : py::none();
             d["mode"] = static_cast<int>(s.mode);
             d["cmd_target"] = list_of(s.cmd_target);
             d["cmd"] = list_of(s.cmd);
             d["t_last_s"] = s.has_t_last ? py::object(py::float_(s.t_last_s)) : py::none();
             d["mode_start_s"] = s.mode_start_s;
             d["gait_time_s"] = s.gait_time_s;
             d["height_integral_m"] = s.height_integral_m;
             py::list ps;
             for (bool b : s.prev_stance) ps.append(b);
             d["prev_stance"] = ps;
             d["standing_up_after_fall"] = s.standing_up_after_fall;
             d["first_tick"] = s.first_tick;
             d["stood_up"] = s.stood_up;
             d["twist_avg"] = list_of(s.twist_avg);
             d["twist_cmd_avg"] = list_of(s.twist_cmd_avg);
             d["twist_integral"] = list_of(s.twist_integral);
             d["p"] = rows_of(s.p);
             d["liftoff"] = rows_of(s.liftoff);
             return d;
           })
      .def("set_state", [](TrotController& c, const py::dict& d) {
        TrotState& s = c.state;
        s.quat = arr_of<4>(d["quat"]);
        s.bias = arr_of<3>(d["bias"]);
        s.omega = arr_of<3>(d["omega"]);
        s.attitude_initialised = d["attitude_initialised"].cast<bool>();
        s.v = arr_of<3>(d["v"]);
        s.accel = arr_of<3>(d["accel"]);
        s.height_m = d["height_m"].cast<double>();
        s.has_imu_stamp = !d["last_imu_stamp_s"].is_none();
        s.last_imu_stamp_s = s.has_imu_stamp ? d["last_imu_stamp_s"].cast<double>() : 0.0;
        const int mode = d["mode"].cast<int>();
        if (mode < 0 || mode > 2) throw std::invalid_argument("TrotController.set_state: mode must be 0, 1 or 2");
        s.mode = static_cast<TrotMode>(mode);
        s.cmd_target = arr_of<3>(d["cmd_target"]);
        s.cmd = arr_of<3>(d["cmd"]);
        s.has_t_last = !d["t_last_s"].is_none();
        s.t_last_s = s.has_t_last ? d["t_last_s"].cast<double>() : 0.0;
        s.mode_start_s = d["mode_start_s"].cast<double>();
        s.gait_time_s = d["gait_time_s"].cast<double>();
        s.height_integral_m = d["height_integral_m"].cast<double>();
        auto ps = d["prev_stance"].cast<std::vector<bool>>();
        if (ps.size() != 4) throw std::invalid_argument("TrotController.set_state: prev_stance needs 4 values");
        for (int i = 0; i < 4; ++i) s.prev_stance[i] = ps[i];
        s.standing_up_after_fall = d["standing_up_after_fall"].cast<bool>();
        s.first_tick = d["first_tick"].cast<bool>();
        s.stood_up = d["stood_up"].cast<bool>();
        s.twist_avg = arr_of<3>(d["twist_avg"]);
        s.twist_cmd_avg = arr_of<3>(d["twist_cmd_avg"]);
        s.twist_integral = arr_of<3>(d["twist_integral"]);
        s.p = rows_from(d["p"]);
        s.liftoff = rows_from(d["liftoff"]);
      });
  m.attr("TROT_BAD_IMU") = kTrotBadImu;
  m.attr("TROT_BAD_ENCODERS") = kTrotBadEncoders;
  m.attr("TROT_FELL") = kTrotFell;
  m.attr("TROT_RECOVERED") = kTrotRecovered;
  m.attr("TROT_COMMAND") = kTrotCommand;
}

}  // namespace msotq
