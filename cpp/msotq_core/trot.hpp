// The A1's trot controller tick (msotq.locomotion.controller.Locomotion.step, STAND and TROT
// modes) in C++: Mahony attitude, leg-IMU velocity and height, Raibert footholds, stance
// forces, leg IK and the joint PD. It is a line-by-line port of the Python reference and must
// give the same bits: the same operations in the same order, libm's functions, and Python's
// float `%`. Built with -ffp-contract=off so that no multiply-add is fused.
#pragma once

#include <array>
#include <functional>
#include <vector>

namespace msotq {

enum class TrotMode : int { kStand = 0, kTrot = 1, kRecover = 2 };

struct TrotParams {
  // gait
  double cycle_s = 0.5, duty_factor = 0.6, swing_height_m = 0.08, body_height_m = 0.28;
  double raibert_gain_s = 0.03, max_foothold_offset_m = 0.15, fast_from_mps = 1.0, fast_reach_growth_s = 0.1;
  double fast_blend_mps = 0.2, fast_cycle_s = 0.42, fast_odometry_skip = 0.3;
  // pd
  double kp_stance = 100.0, kd_stance = 2.0, kp_swing = 60.0, kd_swing = 1.5;
  double body_mass_kg = 12.5, height_kp = 400.0, height_kd = 40.0;
  double attitude_kp = 60.0, attitude_kd = 4.0, velocity_kp = 40.0;
  double tracking_kp = 0.3, tracking_ki_per_s = 1.0;
  // estimator
  double mahony_kp = 1.0, mahony_ki = 0.02, velocity_time_constant_s = 0.05;
  // limits (the acceleration ramp; clipping stays in Python)
  double accel_v = 0.5, accel_v_up = 0.25, accel_s = 0.25, accel_omega = 1.5;  // accel_v_up: while |v| grows
  // the lateral cap a growing |v| waits for (CommandLimits.lateral_cap_*, s_max_mps)
  double s_max = 0.3, lateral_cap_from_v = 0.7, lateral_cap_slope = 1.5, lateral_cap_min = 0.0;
  // falls
  double max_tilt_rad = 0.7, min_height_m = 0.14;
  // geometry and constants, as the Python module computes them
  std::array<std::array<double, 3>, 4> nominal{};  // nominal foot targets, level frame
  std::array<std::array<double, 3>, 4> hip{};      // hip joints in the base frame
  std::array<double, 4> y_off{};                   // ±HIP_OFFSET_M
  std::array<double, 12> q_lo{}, q_hi{}, tau_lim{};
  double thigh_m = 0.2, calf_m = 0.2;
  double r2_lo = 1e-6, r2_hi = 0.16 * 0.9999;  // the IK's reach clamp
  // settle_s: standing after a fall's stand-up; startup_settle_s: standing at start-up.
  double settle_s = 0.5, startup_settle_s = 0.5, stand_up_rate_mps = 0.25, foot_radius_m = 0.02, gravity_mps2 = 9.81;
};

// Everything the controller carries from tick to tick (the Python object's attributes).
struct TrotState {
  // Mahony attitude
  std::array<double, 4> quat{1.0, 0.0, 0.0, 0.0};
  std::array<double, 3> bias{}, omega{};
  bool attitude_initialised = false;
  // leg-IMU estimator
  std::array<double, 3> v{}, accel{0.0, 0.0, 9.81};
  double height_m = 0.28;
  bool has_imu_stamp = false;
  double last_imu_stamp_s = 0.0;
  // controller
  TrotMode mode = TrotMode::kStand;
  std::array<double, 3> cmd_target{}, cmd{};
  bool has_t_last = false;
  double t_last_s = 0.0, mode_start_s = 0.0, gait_time_s = 0.0, height_integral_m = 0.0;
  std::array<bool, 4> prev_stance{true, true, true, true};
  bool standing_up_after_fall = false, first_tick = true, stood_up = false;
  std::array<double, 3> twist_avg{}, twist_cmd_avg{}, twist_integral{};
  std::array<std::array<double, 3>, 4> p{}, liftoff{};
};

// The estimator's output of a tick (msotq.locomotion.estimator.BodyState).
struct TrotBody {
  double roll = 0.0, pitch = 0.0, yaw = 0.0, height_m = 0.0;
  std::array<double, 3> omega{}, v_level{};
  std::array<std::array<double, 3>, 3> R{};
  std::array<std::array<double, 3>, 4> feet{};
  std::array<std::array<std::array<double, 3>, 3>, 4> jac{};
};

// Flags of a tick's outcome.
constexpr int kTrotBadImu = 1;        // non-finite IMU sample: dropped
constexpr int kTrotBadEncoders = 2;   // non-finite encoders: no torque, nothing updated
constexpr int kTrotFell = 4;          // fell this tick: the caller runs the recovery
constexpr int kTrotRecovered = 8;     // stood up after a fall and trots again
constexpr int kTrotCommand = 16;      // `out` holds the joint command

// Vertical forces for three or four stance feet (the caller's least squares, so that the
// bits match NumPy's): columns (1, y, -x) and the wrench -> one force per column.
using TrotDistribute =
    std::function<std::vector<double>(const std::vector<std::array<double, 3>>&, const std::array<double, 3>&)>;

struct TrotOutput {
  std::array<double, 12> tau{}, q_des{}, kp{}, kd{}, ff{};
};

class TrotController {
 public:
  TrotController(const TrotParams& params, TrotDistribute distribute);

  // One control tick. `imu` may be null (no new sample): then stamp, gyro and accel are unused.
  int step(double t_s, const double* q, const double* qd, bool has_imu, double imu_stamp_s,
           const double* gyro, const double* accel, TrotOutput& out);

  void init_attitude(const std::array<double, 4>& quat);
  TrotState state;
  TrotBody body;
  const TrotParams& params() const { return p_; }

 private:
  void update_imu(double stamp_s, const double* gyro, const double* accel);
  void update_body(double dt, const double* q, const double* qd, const std::array<double, 4>& stance_w);
  void enter_stand(double t_s, bool after_fall);
  void gait_step(double dt, const double* q, const double* qd, const std::array<double, 4>& phases,
                 const std::array<bool, 4>& stance, TrotOutput& out);

  TrotParams p_;
  TrotDistribute distribute_;
  double cycle_now_s_ = 0.0;  // the cycle now followed (the fast trot shortens it)
};

}  // namespace msotq
