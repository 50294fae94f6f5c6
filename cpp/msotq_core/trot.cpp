// Line-by-line port of msotq/locomotion/{controller,estimator,gait,kinematics}.py: each
// expression keeps the Python's operand order, so that every tick gives the same bits.
#include "trot.hpp"

#include <cmath>
#include <stdexcept>
#include <utility>

namespace msotq {
namespace {

// Python's min(a, b) and max(a, b) on floats (the first argument wins ties).
inline double pmin(double a, double b) { return b < a ? b : a; }
inline double pmax(double a, double b) { return b > a ? b : a; }

// Python's float % (CPython's float_rem): the remainder takes the divisor's sign.
inline double pmod(double x, double w) {
  double mod = std::fmod(x, w);
  if (mod != 0.0) {
    if ((w < 0) != (mod < 0)) mod += w;
  } else {
    mod = std::copysign(0.0, w);
  }
  return mod;
}

constexpr double kPi = 3.141592653589793;  // math.pi
constexpr double kPhaseOffsets[4] = {0.0, 0.5, 0.5, 0.0};

}  // namespace

TrotController::TrotController(const TrotParams& params, TrotDistribute distribute)
    : p_(params), distribute_(std::move(distribute)) {
  if (!(p_.cycle_s > 0.0) || !(p_.duty_factor > 0.0 && p_.duty_factor < 1.0))
    throw std::invalid_argument("TrotController: cycle_s must be > 0 and duty_factor in (0, 1)");
  if (!(p_.fast_cycle_s > 0.0) || !(p_.fast_blend_mps > 0.0))
    throw std::invalid_argument("TrotController: fast_cycle_s and fast_blend_mps must be > 0");
  cycle_now_s_ = p_.cycle_s;
  if (!(p_.velocity_time_constant_s > 0.0))
    throw std::invalid_argument("TrotController: velocity_time_constant_s must be > 0");
  if (!distribute_) throw std::invalid_argument("TrotController: a force distribution is required");
  state.height_m = p_.body_height_m;
  state.accel = {0.0, 0.0, p_.gravity_mps2};
  state.p = p_.nominal;
  state.liftoff = p_.nominal;
}

void TrotController::init_attitude(const std::array<double, 4>& quat) {
  state.quat = quat;
  state.attitude_initialised = true;
}

void TrotController::update_imu(double stamp_s, const double* gyro, const double* accel) {
  TrotState& s = state;
  if (s.has_imu_stamp && stamp_s <= s.last_imu_stamp_s) return;
  const double dt_s = !s.has_imu_stamp ? 0.005 : pmin(stamp_s - s.last_imu_stamp_s, 0.05);
  s.has_imu_stamp = true;
  s.last_imu_stamp_s = stamp_s;
  if (!s.attitude_initialised)
    throw std::logic_error("TrotController: init_attitude must come before the first IMU sample");
  // MahonyAttitude.update
  const double gx = gyro[0], gy = gyro[1], gz = gyro[2];
  double ax = accel[0], ay = accel[1], az = accel[2];
  const double w = s.quat[0], x = s.quat[1], y = s.quat[2], z = s.quat[3];
  double ex = 0.0, ey = 0.0, ez = 0.0;
  const double norm = std::sqrt(ax * ax + ay * ay + az * az);
  const double G = p_.gravity_mps2;
  if (0.5 * G < norm && norm < 1.5 * G) {
    ax = ax / norm;
    ay = ay / norm;
    az = az / norm;
    const double ux = 2 * (x * z - w * y), uy = 2 * (y * z + w * x), uz = 1 - 2 * (x * x + y * y);
    ex = ay * uz - az * uy;
    ey = az * ux - ax * uz;
    ez = ax * uy - ay * ux;
    s.bias[0] -= p_.mahony_ki * ex * dt_s;
    s.bias[1] -= p_.mahony_ki * ey * dt_s;
    s.bias[2] -= p_.mahony_ki * ez * dt_s;
  }
  s.omega = {gx - s.bias[0], gy - s.bias[1], gz - s.bias[2]};
  // _quat_step
  const double wx = s.omega[0] + p_.mahony_kp * ex, wy = s.omega[1] + p_.mahony_kp * ey,
               wz = s.omega[2] + p_.mahony_kp * ez;
  const double rate = std::sqrt(wx * wx + wy * wy + wz * wz);
  const double angle = rate * dt_s;
  if (!(angle < 1e-12)) {
    const double sn = std::sin(angle / 2.0) / rate;
    const double dw = std::cos(angle / 2.0), dx = wx * sn, dy = wy * sn, dz = wz * sn;
    const double o0 = w * dw - x * dx - y * dy - z * dz, o1 = w * dx + x * dw + y * dz - z * dy,
                 o2 = w * dy - x * dz + y * dw + z * dx, o3 = w * dz + x * dy - y * dx + z * dw;
    const double n = std::sqrt(o0 * o0 + o1 * o1 + o2 * o2 + o3 * o3);
    s.quat = {o0 / n, o1 / n, o2 / n, o3 / n};
  }
  // The raw accelerometer reading carries the velocity between leg corrections.
  s.accel = {accel[0], accel[1], accel[2]};
}

void TrotController::update_body(double dt_s, const double* q, const double* qd,
                                 const std::array<double, 4>& stance_w) {
  TrotState& s = state;
  TrotBody& b = body;
  const double w = s.quat[0], x = s.quat[1], y = s.quat[2], z = s.quat[3];
  const double r20 = 2 * (x * z - w * y), r21 = 2 * (y * z + w * x), r22 = 1 - 2 * (x * x + y * y);
  const double r00 = 1 - 2 * (y * y + z * z), r10 = 2 * (x * y + w * z);
  const double pitch = -std::asin(pmax(-1.0, pmin(1.0, r20)));
  const double roll = std::atan2(r21, r22);
  const double yaw = std::atan2(r10, r00);
  const double cr = std::cos(roll), sr = std::sin(roll), cp = std::cos(pitch), sp = std::sin(pitch);
  b.R = {{{cp, sp * sr, sp * cr}, {0.0, cr, -sr}, {-sp, cp * sr, cp * cr}}};
  const auto& R = b.R;
  const double ox = s.omega[0], oy = s.omega[1], oz = s.omega[2];
  const double ax = s.accel[0], ay = s.accel[1], az = s.accel[2];
  auto& v = s.v;
  for (int i = 0; i < 3; ++i) {
    const auto& Ri = R[i];
    v[i] += (Ri[0] * ax + Ri[1] * ay + Ri[2] * az - (i == 2 ? p_.gravity_mps2 : 0.0)) * dt_s;
  }
  double total = 0.0, hz = 0.0, wcx = 0.0, wcy = 0.0;
  double vb[3] = {0.0, 0.0, 0.0};
  const double lt = p_.thigh_m, lc = p_.calf_m;
  for (int leg = 0; leg < 4; ++leg) {
    const int k = 3 * leg;
    // leg_fk_jacobian
    const double y_off = p_.y_off[leg];
    const double s1 = std::sin(q[k]), c1 = std::cos(q[k]);
    const double s2 = std::sin(q[k + 1]), c2 = std::cos(q[k + 1]);
    const double s23 = std::sin(q[k + 1] + q[k + 2]), c23 = std::cos(q[k + 1] + q[k + 2]);
    const double fx = -lt * s2 - lc * s23;
    const double z_leg = -lt * c2 - lc * c23;
    const double dz2 = lt * s2 + lc * s23;
    const double dz3 = lc * s23;
    const auto& hip = p_.hip[leg];
    auto& pf = b.feet[leg];
    pf = {fx + hip[0], c1 * y_off - s1 * z_leg + hip[1], s1 * y_off + c1 * z_leg + hip[2]};
    auto& J = b.jac[leg];
    J = {{{0.0, z_leg, -lc * c23}, {-s1 * y_off - c1 * z_leg, -s1 * dz2, -s1 * dz3},
          {c1 * y_off - s1 * z_leg, c1 * dz2, c1 * dz3}}};
    const double wgt = stance_w[leg];
    if (wgt <= 0.0) continue;
    const double d1 = qd[k], d2 = qd[k + 1], d3 = qd[k + 2];
    for (int i = 0; i < 3; ++i) vb[i] -= wgt * (J[i][0] * d1 + J[i][1] * d2 + J[i][2] * d3);
    vb[0] -= wgt * (oy * pf[2] - oz * pf[1]);
    vb[1] -= wgt * (oz * pf[0] - ox * pf[2]);
    vb[2] -= wgt * (ox * pf[1] - oy * pf[0]);
    hz -= wgt * (R[2][0] * pf[0] + R[2][1] * pf[1] + R[2][2] * pf[2]);
    wcx += wgt * d1;
    wcy += wgt * (d2 + d3);
    total += wgt;
  }
  if (total > 0.0) {
    double vl[3];
    for (int i = 0; i < 3; ++i) vl[i] = (R[i][0] * vb[0] + R[i][1] * vb[1] + R[i][2] * vb[2]) / total;
    vl[0] += (oy + wcy / total) * p_.foot_radius_m;
    vl[1] -= (ox + wcx / total) * p_.foot_radius_m;
    const double alpha = pmin(1.0, dt_s / p_.velocity_time_constant_s);
    for (int i = 0; i < 3; ++i) v[i] += alpha * (vl[i] - v[i]);
    s.height_m += pmin(1.0, dt_s / 0.02) * (hz / total - s.height_m);
  }
  b.roll = roll;
  b.pitch = pitch;
  b.yaw = yaw;
  b.omega = {ox, oy, oz};
  b.v_level = v;
  b.height_m = s.height_m;
}

void TrotController::enter_stand(double t_s, bool after_fall) {
  TrotState& s = state;
  s.mode = TrotMode::kStand;
  s.mode_start_s = t_s;
  s.standing_up_after_fall = after_fall;
  s.v = {0.0, 0.0, 0.0};
  s.height_integral_m = 0.0;
  s.twist_avg = {0.0, 0.0, 0.0};
  s.twist_cmd_avg = {0.0, 0.0, 0.0};
  s.twist_integral = {0.0, 0.0, 0.0};
  const auto& R = body.R;
  for (int leg = 0; leg < 4; ++leg) {
    const auto& f = body.feet[leg];
    for (int i = 0; i < 3; ++i) s.p[leg][i] = R[i][0] * f[0] + R[i][1] * f[1] + R[i][2] * f[2];
  }
}

int TrotController::step(double t_s, const double* q, const double* qd, bool has_imu, double imu_stamp_s,
                         const double* gyro, const double* accel, TrotOutput& out) {
  TrotState& s = state;
  int flags = 0;
  if (has_imu) {
    double gs = 0.0, as = 0.0;
    for (int i = 0; i < 3; ++i) gs += gyro[i];
    for (int i = 0; i < 3; ++i) as += accel[i];
    if (!std::isfinite(gs + as)) {
      flags |= kTrotBadImu;
      has_imu = false;
    }
  }
  double sq = 0.0, sqd = 0.0;
  for (int i = 0; i < 12; ++i) sq += q[i];
  for (int i = 0; i < 12; ++i) sqd += qd[i];
  if (!std::isfinite(sq + sqd)) return flags | kTrotBadEncoders;
  if (s.mode == TrotMode::kRecover) throw std::logic_error("TrotController: the recovery runs in Python");
  if (!s.has_t_last) {
    s.has_t_last = true;
    s.t_last_s = t_s;
    s.mode_start_s = t_s;
  }
  const double dt = pmin(pmax(t_s - s.t_last_s, 0.0), 0.05);
  s.t_last_s = t_s;
  if (has_imu) update_imu(imu_stamp_s, gyro, accel);
  // _ramp_command
  const bool speeding_up = s.cmd[0] * (s.cmd_target[0] - s.cmd[0]) > 0.0 || s.cmd[0] == 0.0;
  const double rates[3] = {speeding_up ? p_.accel_v_up : p_.accel_v, p_.accel_s, p_.accel_omega};
  const double v_before = s.cmd[0];
  for (int i = 0; i < 3; ++i) {
    const double st = rates[i] * dt;
    s.cmd[i] += pmin(st, pmax(-st, s.cmd_target[i] - s.cmd[i]));
  }
  // A growing |v| waits while the side step is above its cap at that |v| (v_for_lateral_mps).
  if (std::fabs(s.cmd[0]) > std::fabs(v_before)) {
    const double a = std::fabs(s.cmd[1]);
    if (!(a <= p_.lateral_cap_min || p_.lateral_cap_slope <= 0.0 || a <= 0.0)) {
      const double v_ok = p_.lateral_cap_from_v + pmax(0.0, p_.s_max - a) / p_.lateral_cap_slope;
      if (std::fabs(s.cmd[0]) > v_ok) s.cmd[0] = std::copysign(pmax(std::fabs(v_before), v_ok), s.cmd[0]);
    }
  }
  const double duty = p_.duty_factor;
  // fast_blend
  const double blend = pmin(1.0, pmax(0.0, (std::fabs(s.cmd[0]) - p_.fast_from_mps) / p_.fast_blend_mps));
  cycle_now_s_ = p_.cycle_s + (p_.fast_cycle_s - p_.cycle_s) * blend;
  std::array<double, 4> phases{0.0, 0.0, 0.0, 0.0};
  std::array<bool, 4> stance{true, true, true, true};
  std::array<double, 4> stance_w{1.0, 1.0, 1.0, 1.0};
  if (s.mode == TrotMode::kTrot) {
    const double base = s.gait_time_s / p_.cycle_s;
    const double skip = 0.05 + (p_.fast_odometry_skip - 0.05) * blend;
    for (int leg = 0; leg < 4; ++leg) {
      const double ph = pmod(base + kPhaseOffsets[leg], 1.0);
      phases[leg] = ph;
      stance[leg] = ph < duty;
      stance_w[leg] = (skip * duty < ph && ph < 0.9 * duty) ? 1.0 : 0.0;
    }
  }
  update_body(dt, q, qd, stance_w);
  if (s.first_tick) {
    s.first_tick = false;
    enter_stand(t_s, false);
  }
  const TrotBody& b = body;
  const bool tipped = std::fabs(b.roll) > p_.max_tilt_rad || std::fabs(b.pitch) > p_.max_tilt_rad;
  if (tipped || (s.mode == TrotMode::kTrot && b.height_m < p_.min_height_m)) return flags | kTrotFell;
  const double settle_s = s.standing_up_after_fall ? p_.settle_s : p_.startup_settle_s;
  if (s.mode == TrotMode::kStand && t_s - s.mode_start_s >= settle_s && s.stood_up) {
    if (s.standing_up_after_fall) flags |= kTrotRecovered;
    s.mode = TrotMode::kTrot;
    s.gait_time_s = 0.0;
    s.prev_stance = {true, true, true, true};
  }
  if (s.mode == TrotMode::kTrot) s.gait_time_s += dt * (p_.cycle_s / cycle_now_s_);
  gait_step(dt, q, qd, phases, stance, out);
  return flags | kTrotCommand;
}

void TrotController::gait_step(double dt, const double* q, const double* qd, const std::array<double, 4>& phases,
                               const std::array<bool, 4>& stance, TrotOutput& out) {
  TrotState& s = state;
  const TrotBody& b = body;
  const bool trot = s.mode == TrotMode::kTrot;
  const double vx_c = trot ? s.cmd[0] : 0.0, vy_c = trot ? s.cmd[1] : 0.0, w_c = trot ? s.cmd[2] : 0.0;
  const double vx_e = b.v_level[0], vy_e = b.v_level[1], vz_e = b.v_level[2];
  const double w_e = b.omega[2];

  const double h_err = p_.body_height_m - b.height_m;
  s.height_integral_m = pmin(0.03, pmax(-0.03, s.height_integral_m + 2.0 * h_err * dt));
  const double z_stance = -(p_.body_height_m + s.height_integral_m);

  double sx = vx_c, sy = vy_c, sw = w_c;
  if (trot) {
    const double a = pmin(1.0, dt / p_.cycle_s);
    const double est[3] = {vx_e, vy_e, w_e};
    const double cmd[3] = {vx_c, vy_c, w_c};
    double trim[3];
    for (int i = 0; i < 3; ++i) {
      s.twist_avg[i] += (est[i] - s.twist_avg[i]) * a;
      s.twist_cmd_avg[i] += (cmd[i] - s.twist_cmd_avg[i]) * a;
      const double err = s.twist_cmd_avg[i] - s.twist_avg[i];
      s.twist_integral[i] = pmin(0.3, pmax(-0.3, s.twist_integral[i] + p_.tracking_ki_per_s * err * dt));
      trim[i] = p_.tracking_kp * err + s.twist_integral[i];
    }
    sx = vx_c + trim[0];
    sy = vy_c + trim[1];
    sw = w_c + trim[2];
  }

  const double half_stance = cycle_now_s_ * p_.duty_factor / 2.0;
  const double k_r = p_.raibert_gain_s;
  const double reach_y = p_.max_foothold_offset_m;
  const double reach_x = reach_y + p_.fast_reach_growth_s * pmax(0.0, std::fabs(vx_c) - p_.fast_from_mps);
  auto& targets = s.p;
  for (int leg = 0; leg < 4; ++leg) {
    auto& p = targets[leg];
    if (s.prev_stance[leg] && !stance[leg]) s.liftoff[leg] = p;
    const double nx = p_.nominal[leg][0], ny = p_.nominal[leg][1];
    if (!trot) {
      const double a = pmin(1.0, dt / 0.3);
      p[0] += (nx - p[0]) * a;
      p[1] += (ny - p[1]) * a;
      const double rise = p_.stand_up_rate_mps * dt;
      p[2] += pmin(rise, pmax(-rise, z_stance - p[2]));
    } else if (stance[leg]) {
      const double x = p[0], y = p[1];
      p[0] = x - (sx - sw * y) * dt;
      p[1] = y - (sy + sw * x) * dt;
      p[2] = z_stance;
    } else {
      // raibert_foothold
      const double vhx_e = vx_e - w_e * ny, vhy_e = vy_e + w_e * nx;
      const double vhx_c = vx_c - w_c * ny, vhy_c = vy_c + w_c * nx;
      double lx = nx + vhx_e * half_stance + k_r * (vhx_e - vhx_c);
      double ly = ny + vhy_e * half_stance + k_r * (vhy_e - vhy_c);
      lx = nx + pmin(reach_x, pmax(-reach_x, lx - nx));
      ly = ny + pmin(reach_y, pmax(-reach_y, ly - ny));
      const double prog = pmin(1.0, pmax(0.0, (phases[leg] - p_.duty_factor) / (1.0 - p_.duty_factor)));
      const double frac = prog <= 0.5 ? 0.8 * std::sin(prog * kPi) : 0.8 + (prog - 0.5) * 0.4;
      const double x0 = s.liftoff[leg][0], y0 = s.liftoff[leg][1], z0 = s.liftoff[leg][2];
      p[0] = x0 + (lx - x0) * frac;
      p[1] = y0 + (ly - y0) * frac;
      // swing_z
      const double z_top = pmax(z0, z_stance) + p_.swing_height_m;
      const double qa = 2.0 * (z0 + z_stance) - 4.0 * z_top;
      const double qb = 4.0 * z_top - 3.0 * z0 - z_stance;
      p[2] = (qa * prog + qb) * prog + z0;
    }
  }
  s.prev_stance = stance;
  if (!trot) {
    bool all = true;
    for (const auto& p : targets) all = all && std::fabs(p[2] - z_stance) < 2e-3;
    s.stood_up = all;
  }

  // _stance_forces: level-frame ground reaction of each stance foot.
  std::array<bool, 4> has_f{false, false, false, false};
  std::array<std::array<double, 3>, 4> f{};
  int n = 0;
  for (int leg = 0; leg < 4; ++leg) n += stance[leg] ? 1 : 0;
  if (n > 0) {
    const double vx = b.v_level[0], vy = b.v_level[1], vz = b.v_level[2];
    const double wx = b.omega[0], wy = b.omega[1];
    const double fz_total = p_.body_mass_kg * 9.81 + p_.height_kp * (p_.body_height_m - b.height_m) - p_.height_kd * vz;
    const double mx = -p_.attitude_kp * b.roll - p_.attitude_kd * wx;
    const double my = -p_.attitude_kp * b.pitch - p_.attitude_kd * wy;
    std::vector<std::array<double, 3>> cols;
    int idx[4];
    for (int leg = 0; leg < 4; ++leg) {
      if (!stance[leg]) continue;
      idx[cols.size()] = leg;
      cols.push_back({1.0, targets[leg][1], -targets[leg][0]});
    }
    const std::array<double, 3> wrench{fz_total, mx, my};
    std::vector<double> fz;
    if (n == 1) {
      fz = {wrench[0]};
    } else if (n == 2) {
      const auto& a = cols[0];
      const auto& c = cols[1];
      // Python's sum() starts from 0, which turns a leading -0.0 into 0.0.
      const double m00 = 0.0 + a[0] * a[0] + a[1] * a[1] + a[2] * a[2];
      const double m01 = 0.0 + a[0] * c[0] + a[1] * c[1] + a[2] * c[2];
      const double m11 = 0.0 + c[0] * c[0] + c[1] * c[1] + c[2] * c[2];
      const double r0 = 0.0 + a[0] * wrench[0] + a[1] * wrench[1] + a[2] * wrench[2];
      const double r1 = 0.0 + c[0] * wrench[0] + c[1] * wrench[1] + c[2] * wrench[2];
      const double det = m00 * m11 - m01 * m01;
      if (std::fabs(det) < 1e-12)
        fz = {wrench[0] / 2.0, wrench[0] / 2.0};
      else
        fz = {(m11 * r0 - m01 * r1) / det, (m00 * r1 - m01 * r0) / det};
    } else {
      fz = distribute_(cols, wrench);
      if (static_cast<int>(fz.size()) != n)
        throw std::runtime_error("TrotController: the force distribution returned the wrong count");
    }
    double ex, ey;
    if (s.mode == TrotMode::kTrot) {
      ex = s.cmd[0] - vx;
      ey = s.cmd[1] - vy;
    } else {
      ex = -vx;
      ey = -vy;
    }
    const double fx = pmin(30.0, pmax(-30.0, p_.velocity_kp * ex / n));
    const double fy = pmin(30.0, pmax(-30.0, p_.velocity_kp * ey / n));
    for (int j = 0; j < n; ++j) {
      has_f[idx[j]] = true;
      f[idx[j]] = {fx, fy, pmin(250.0, pmax(0.0, fz[j]))};
    }
  }
  (void)vz_e;

  const auto& R = b.R;
  const double lt = p_.thigh_m, lc = p_.calf_m;
  for (int leg = 0; leg < 4; ++leg) {
    const int k = 3 * leg;
    // leg_ik: the level-frame targets serve as base-frame targets.
    const auto& hip = p_.hip[leg];
    const double px = targets[leg][0] - hip[0], py = targets[leg][1] - hip[1], pz = targets[leg][2] - hip[2];
    const double y_off = p_.y_off[leg];
    const double r_yz2 = pmax(py * py + pz * pz, y_off * y_off + 1e-6);
    const double z_leg = -std::sqrt(r_yz2 - y_off * y_off);
    double a0 = std::atan2(pz, py) - std::atan2(z_leg, y_off);
    a0 = pmod(a0 + kPi, 2 * kPi) - kPi;
    const double r2 = pmin(pmax(px * px + z_leg * z_leg, p_.r2_lo), p_.r2_hi);
    double a2 = -std::acos(pmin(1.0, pmax(-1.0, (r2 - lt * lt - lc * lc) / (2 * lt * lc))));
    double a1 = std::atan2(-px, -z_leg) - std::atan2(lc * std::sin(a2), lt + lc * std::cos(a2));
    a0 = a0 > p_.q_hi[k] ? p_.q_hi[k] : (a0 < p_.q_lo[k] ? p_.q_lo[k] : a0);
    a1 = a1 > p_.q_hi[k + 1] ? p_.q_hi[k + 1] : (a1 < p_.q_lo[k + 1] ? p_.q_lo[k + 1] : a1);
    a2 = a2 > p_.q_hi[k + 2] ? p_.q_hi[k + 2] : (a2 < p_.q_lo[k + 2] ? p_.q_lo[k + 2] : a2);
    out.q_des[k] = a0;
    out.q_des[k + 1] = a1;
    out.q_des[k + 2] = a2;
    double kp, kd;
    if (stance[leg]) {
      kp = p_.kp_stance;
      kd = p_.kd_stance;
    } else {
      kp = p_.kp_swing;
      kd = p_.kd_swing;
    }
    out.kp[k] = out.kp[k + 1] = out.kp[k + 2] = kp;
    out.kd[k] = out.kd[k + 1] = out.kd[k + 2] = kd;
    double t0 = kp * (a0 - q[k]) - kd * qd[k];
    double t1 = kp * (a1 - q[k + 1]) - kd * qd[k + 1];
    double t2 = kp * (a2 - q[k + 2]) - kd * qd[k + 2];
    out.ff[k] = out.ff[k + 1] = out.ff[k + 2] = 0.0;
    if (has_f[leg]) {
      // Ground reaction f (level frame) -> base frame (R^T f) -> joint torques -J^T f.
      const double fx = f[leg][0], fy = f[leg][1], fz = f[leg][2];
      const double b0 = R[0][0] * fx + R[1][0] * fy + R[2][0] * fz;
      const double b1 = R[0][1] * fx + R[1][1] * fy + R[2][1] * fz;
      const double b2 = R[0][2] * fx + R[1][2] * fy + R[2][2] * fz;
      const auto& J = b.jac[leg];
      const double f0 = -(J[0][0] * b0 + J[1][0] * b1 + J[2][0] * b2);
      const double f1 = -(J[0][1] * b0 + J[1][1] * b1 + J[2][1] * b2);
      const double f2 = -(J[0][2] * b0 + J[1][2] * b1 + J[2][2] * b2);
      out.ff[k] = f0;
      out.ff[k + 1] = f1;
      out.ff[k + 2] = f2;
      t0 += f0;
      t1 += f1;
      t2 += f2;
    }
    double m = p_.tau_lim[k];
    out.tau[k] = t0 > m ? m : (t0 < -m ? -m : t0);
    m = p_.tau_lim[k + 1];
    out.tau[k + 1] = t1 > m ? m : (t1 < -m ? -m : t1);
    m = p_.tau_lim[k + 2];
    out.tau[k + 2] = t2 > m ? m : (t2 < -m ? -m : t2);
  }
}

}  // namespace msotq
