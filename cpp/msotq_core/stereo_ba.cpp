#include "stereo_ba.hpp"

#include "cholesky.hpp"
#include "lio.hpp"  // exp_so3, log_so3
#include "mat3.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

namespace msotq {
namespace {

// GTSAM's LevenbergMarquardtParams defaults, so that both backends take the same steps.
constexpr double kLambdaInitial = 1e-5, kLambdaFactor = 10.0, kLambdaUpperBound = 1e5;
constexpr double kMinModelFidelity = 1e-3, kRelativeErrorTol = 1e-5, kAbsoluteErrorTol = 1e-5;

struct Pose {
  double R[9];  // R_world_cam
  double t[3];
};

struct Tie {
  int k;           // keyframe k-1 to k
  double Rm_t[9];  // R_measᵀ
  double inv_sigma;
};

struct Problem {
  StereoBaParams p;
  int K = 0;
  std::int64_t M = 0, N = 0;
  const std::int64_t* idx = nullptr;
  const double* px = nullptr;
  double k_huber = 0.0;  // on the whitened residual's norm
  std::vector<Tie> ties;
  // Observations of each point from the free keyframes (1..K-1), CSR: the Schur complement
  // couples exactly these.
  std::vector<std::int64_t> start, obs;
};

// GTSAM's Huber on the norm of a factor's whole whitened residual (noiseModel::Robust).
inline double huber_loss(double r, double k) { return r <= k ? 0.5 * r * r : k * r - 0.5 * k * k; }
inline double huber_weight(double r, double k) { return r <= k ? 1.0 : k / r; }

// Whitened residual (predicted − measured) of observation i and, when Jc is given, its
// Jacobians wrt the pose's [ω, ρ] and the point. Returns its length (3 stereo, 2 mono).
int observe(const Problem& pr, const Pose& T, const double* X, std::int64_t i, double e[3],
            double (*Jc)[6] = nullptr, double (*Jp)[3] = nullptr) {
  const StereoBaParams& p = pr.p;
  const double* m = &pr.px[3 * i];
  const double d[3] = {X[0] - T.t[0], X[1] - T.t[1], X[2] - T.t[2]};
  double pc[3];
  mat_t_vec(T.R, d, pc);
  const double x = pc[0], y = pc[1], z = pc[2];
  const double s = 1.0 / p.pixel_sigma_px;
  if (!(z > 0.0)) {
    // As GTSAM's projection factors on a cheirality failure: a constant residual of 2 fx
    // with zero Jacobians, which switches the factor off while the point is behind (so a
    // mis-triangulated landmark does not stop the whole window).
    const int n = std::isnan(m[1]) ? 2 : 3;
    for (int r = 0; r < n; ++r) {
      e[r] = 2.0 * p.fx * s;
      if (Jc) {
        std::fill(Jc[r], Jc[r] + 6, 0.0);
        std::fill(Jp[r], Jp[r] + 3, 0.0);
      }
    }
    return n;
  }
  const double iz = 1.0 / z;
  double A[3][3];  // d(whitened pixel)/d p_c, one row per residual
  int n = 0;
  e[n] = (p.fx * x * iz + p.cx - m[0]) * s;
  A[n][0] = p.fx * iz * s, A[n][1] = 0.0, A[n][2] = -p.fx * x * iz * iz * s;
  ++n;
  if (!std::isnan(m[1])) {
    const double xr = x - p.baseline_m;
    e[n] = (p.fx * xr * iz + p.cx - m[1]) * s;
    A[n][0] = p.fx * iz * s, A[n][1] = 0.0, A[n][2] = -p.fx * xr * iz * iz * s;
    ++n;
  }
  e[n] = (p.fy * y * iz + p.cy - m[2]) * s;
  A[n][0] = 0.0, A[n][1] = p.fy * iz * s, A[n][2] = -p.fy * y * iz * iz * s;
  ++n;
  if (Jc) {
    // Under the right perturbation d p_c = [p_c]× ω − ρ, and d p_c / dX = Rᵀ.
    for (int r = 0; r < n; ++r) {
      cross(A[r], pc, Jc[r]);
      for (int c = 0; c < 3; ++c) Jc[r][3 + c] = -A[r][c];
      for (int c = 0; c < 3; ++c) Jp[r][c] = A[r][0] * T.R[3 * c] + A[r][1] * T.R[3 * c + 1] + A[r][2] * T.R[3 * c + 2];
    }
  }
  return n;
}

// r = Log(R_measᵀ R_{k-1}ᵀ R_k) / σ and, when J1 is given, dr/dω_{k-1} and dr/dω_k.
void tie_residual(const Tie& tie, const Pose& a, const Pose& b, double r[3], double (*J1)[3] = nullptr,
                  double (*J2)[3] = nullptr) {
  double Rab[9], E[9];
  mat_t_mul3(a.R, b.R, Rab);
  mat_mul3(tie.Rm_t, Rab, E);
  log_so3(E, r);
  if (J1) {
    // Log(E Exp(ω)) ≈ Log(E) + Jr⁻¹ ω, and perturbing R_{k-1} right-multiplies E by
    // Exp(−R_abᵀ ω).
    const double th2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2], th = std::sqrt(th2);
    const double c2 = th < 1e-4 ? 1.0 / 12.0 + th2 / 720.0
                                : 1.0 / th2 - (1.0 + std::cos(th)) / (2.0 * th * std::sin(th));
    const double K[9] = {0, -r[2], r[1], r[2], 0, -r[0], -r[1], r[0], 0};
    double K2[9], Jinv[9];
    mat_mul3(K, K, K2);
    for (int i = 0; i < 9; ++i) Jinv[i] = (i % 4 == 0 ? 1.0 : 0.0) + 0.5 * K[i] + c2 * K2[i];
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) {
        J1[i][j] = -(Jinv[3 * i] * Rab[3 * j] + Jinv[3 * i + 1] * Rab[3 * j + 1] + Jinv[3 * i + 2] * Rab[3 * j + 2]) * tie.inv_sigma;
        J2[i][j] = Jinv[3 * i + j] * tie.inv_sigma;
      }
  }
  for (int a3 = 0; a3 < 3; ++a3) r[a3] *= tie.inv_sigma;
}

// The robust cost Σ ρ(‖e‖) + ½‖r_gyro‖².
double total_cost(const Problem& pr, const std::vector<Pose>& T, const std::vector<double>& X) {
  double cost = 0.0, e[3];
  for (std::int64_t i = 0; i < pr.N; ++i) {
    const int n = observe(pr, T[pr.idx[2 * i]], &X[3 * pr.idx[2 * i + 1]], i, e);
    double sq = 0.0;
    for (int r = 0; r < n; ++r) sq += e[r] * e[r];
    cost += huber_loss(std::sqrt(sq), pr.k_huber);
  }
  for (const Tie& tie : pr.ties) {
    double r[3];
    tie_residual(tie, T[tie.k - 1], T[tie.k], r);
    cost += 0.5 * (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]);
  }
  return cost;
}

// Gauss–Newton normal equations H δ = g (g = −∇) with the IRLS weights of this linearisation,
// split as [U W; Wᵀ V] over [free cameras; points].
struct Normal {
  int n6 = 0;                 // 6 (K − 1)
  std::vector<double> U, gc;  // n6 x n6, n6
  std::vector<double> V, gp;  // M x 3x3, M x 3
  std::vector<double> W;      // N x 6x3 (observations from keyframe 0 leave theirs zero)
  double lin0 = 0.0;          // the linearised cost at δ = 0 (not the robust cost)
};

void linearise(const Problem& pr, const std::vector<Pose>& T, const std::vector<double>& X, Normal& ne) {
  const int n6 = 6 * (pr.K - 1);
  ne.n6 = n6;
  ne.U.assign(static_cast<std::size_t>(n6 * n6), 0.0);
  ne.gc.assign(static_cast<std::size_t>(n6), 0.0);
  ne.V.assign(static_cast<std::size_t>(9 * pr.M), 0.0);
  ne.gp.assign(static_cast<std::size_t>(3 * pr.M), 0.0);
  ne.W.assign(static_cast<std::size_t>(18 * pr.N), 0.0);
  ne.lin0 = 0.0;
  double e[3], Jc[3][6], Jp[3][3];
  for (std::int64_t i = 0; i < pr.N; ++i) {
    const std::int64_t kf = pr.idx[2 * i], j = pr.idx[2 * i + 1];
    const int n = observe(pr, T[kf], &X[3 * j], i, e, Jc, Jp);
    double sq = 0.0;
    for (int r = 0; r < n; ++r) sq += e[r] * e[r];
    const double w = huber_weight(std::sqrt(sq), pr.k_huber);
    ne.lin0 += 0.5 * w * sq;
    double* V = &ne.V[9 * j];
    double* gp = &ne.gp[3 * j];
    for (int r = 0; r < n; ++r)
      for (int a = 0; a < 3; ++a) {
        gp[a] -= w * Jp[r][a] * e[r];
        for (int b = 0; b < 3; ++b) V[3 * a + b] += w * Jp[r][a] * Jp[r][b];
      }
    if (kf == 0) continue;  // the gauge: keyframe 0 does not move
    const int c = 6 * static_cast<int>(kf - 1);
    double* W = &ne.W[18 * i];
    for (int r = 0; r < n; ++r)
      for (int a = 0; a < 6; ++a) {
        const double wj = w * Jc[r][a];
        ne.gc[c + a] -= wj * e[r];
        for (int b = 0; b < 6; ++b) ne.U[(c + a) * n6 + c + b] += wj * Jc[r][b];
        for (int b = 0; b < 3; ++b) W[3 * a + b] += wj * Jp[r][b];
      }
  }
  for (const Tie& tie : pr.ties) {
    double r[3], J[2][3][3];
    tie_residual(tie, T[tie.k - 1], T[tie.k], r, J[0], J[1]);
    ne.lin0 += 0.5 * (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]);
    // Only the rotation columns of the two cameras; a fixed keyframe 0 drops out.
    const int cam[2] = {tie.k - 2, tie.k - 1};
    for (int s = 0; s < 2; ++s) {
      if (cam[s] < 0) continue;
      for (int a = 0; a < 3; ++a) {
        const int ra = 6 * cam[s] + a;
        for (int q = 0; q < 3; ++q) ne.gc[ra] -= J[s][q][a] * r[q];
        for (int s2 = 0; s2 < 2; ++s2) {
          if (cam[s2] < 0) continue;
          for (int b = 0; b < 3; ++b) {
            double h = 0.0;
            for (int q = 0; q < 3; ++q) h += J[s][q][a] * J[s2][q][b];
            ne.U[ra * n6 + 6 * cam[s2] + b] += h;
          }
        }
      }
    }
  }
}

// The damped step (H + λI) δ = g: each point's 3x3 block is eliminated, the reduced camera
// system S = U + λI − W (V + λI)⁻¹ Wᵀ solved (its lower triangle only), and the points
// back-substituted. False when a factorisation fails.
bool solve(const Problem& pr, const Normal& ne, double lambda, std::vector<double>& dc, std::vector<double>& dp) {
  const int n6 = ne.n6;
  std::vector<double> S = ne.U, Vinv(static_cast<std::size_t>(9 * pr.M)), Y;
  for (int i = 0; i < n6; ++i) S[i * n6 + i] += lambda;
  dc = ne.gc;
  for (std::int64_t j = 0; j < pr.M; ++j) {
    double L[9];
    std::copy(&ne.V[9 * j], &ne.V[9 * j] + 9, L);
    for (int a = 0; a < 3; ++a) L[4 * a] += lambda;
    if (!cholesky(3, L)) return false;
    double* Vi = &Vinv[9 * j];
    for (int c = 0; c < 3; ++c) {
      double col[3] = {0.0, 0.0, 0.0};
      col[c] = 1.0;
      chol_solve(3, L, col);
      for (int a = 0; a < 3; ++a) Vi[3 * a + c] = col[a];
    }
    const std::int64_t b0 = pr.start[j], b1 = pr.start[j + 1];
    Y.assign(static_cast<std::size_t>(18 * (b1 - b0)), 0.0);
    const double* gp = &ne.gp[3 * j];
    for (std::int64_t a = b0; a < b1; ++a) {
      const std::int64_t ia = pr.obs[a];
      const double* Wa = &ne.W[18 * ia];
      double* Ya = &Y[18 * (a - b0)];  // W_a V⁻¹
      for (int r = 0; r < 6; ++r)
        for (int c = 0; c < 3; ++c) Ya[3 * r + c] = Wa[3 * r] * Vi[c] + Wa[3 * r + 1] * Vi[3 + c] + Wa[3 * r + 2] * Vi[6 + c];
      const int ca = 6 * static_cast<int>(pr.idx[2 * ia] - 1);
      for (int r = 0; r < 6; ++r) dc[ca + r] -= Ya[3 * r] * gp[0] + Ya[3 * r + 1] * gp[1] + Ya[3 * r + 2] * gp[2];
      for (std::int64_t b = b0; b < b1; ++b) {
        const std::int64_t ib = pr.obs[b];
        const double* Wb = &ne.W[18 * ib];
        const int cb = 6 * static_cast<int>(pr.idx[2 * ib] - 1);
        if (cb > ca) continue;  // the Cholesky reads only the lower triangle
        for (int r = 0; r < 6; ++r)
          for (int s = 0; s < 6; ++s)
            S[(ca + r) * n6 + cb + s] -= Ya[3 * r] * Wb[3 * s] + Ya[3 * r + 1] * Wb[3 * s + 1] + Ya[3 * r + 2] * Wb[3 * s + 2];
      }
    }
  }
  if (!cholesky(n6, S.data())) return false;
  chol_solve(n6, S.data(), dc.data());
  dp.assign(static_cast<std::size_t>(3 * pr.M), 0.0);
  for (std::int64_t j = 0; j < pr.M; ++j) {
    double t[3] = {ne.gp[3 * j], ne.gp[3 * j + 1], ne.gp[3 * j + 2]};
    for (std::int64_t a = pr.start[j]; a < pr.start[j + 1]; ++a) {
      const std::int64_t ia = pr.obs[a];
      const double* Wa = &ne.W[18 * ia];
      const double* d = &dc[6 * (pr.idx[2 * ia] - 1)];
      for (int c = 0; c < 3; ++c)
        for (int r = 0; r < 6; ++r) t[c] -= Wa[3 * r + c] * d[r];
    }
    mat_vec(&Vinv[9 * j], t, &dp[3 * j]);
  }
  return true;
}

void retract(const std::vector<Pose>& T, const std::vector<double>& X, const std::vector<double>& dc,
             const std::vector<double>& dp, std::vector<Pose>& T_out, std::vector<double>& X_out) {
  T_out = T;
  for (std::size_t k = 1; k < T.size(); ++k) {
    const double* d = &dc[6 * (k - 1)];
    double dR[9], dt[3];
    exp_so3(d, dR);
    mat_mul3(T[k].R, dR, T_out[k].R);
    mat_vec(T[k].R, d + 3, dt);
    for (int a = 0; a < 3; ++a) T_out[k].t[a] += dt[a];
  }
  X_out.resize(X.size());
  for (std::size_t i = 0; i < X.size(); ++i) X_out[i] = X[i] + dp[i];
}

void check_positive(double v, const char* what) {
  if (!(v > 0.0) || !std::isfinite(v))
    throw std::invalid_argument(std::string("stereo_window_ba: ") + what + " must be finite and > 0");
}

}  // namespace

StereoBaResult stereo_window_ba(const double* poses, std::int64_t n_kf, const double* points,
                                std::int64_t n_points, const std::int64_t* obs_index,
                                const double* obs_px, std::int64_t n_obs,
                                const double* gyro_R_prev_cur, const double* gyro_sigma_rad,
                                const StereoBaParams& params) {
  const std::string fn = "stereo_window_ba: ";
  if (n_kf < 2) throw std::invalid_argument(fn + "poses: need K >= 2 keyframes");
  if (n_points < 0 || n_obs < 0) throw std::invalid_argument(fn + "negative point or observation count");
  check_positive(params.fx, "fx");
  check_positive(params.fy, "fy");
  check_positive(params.baseline_m, "baseline_m");
  check_positive(params.pixel_sigma_px, "pixel_sigma_px");
  check_positive(params.huber_px, "huber_px");
  if (!std::isfinite(params.cx) || !std::isfinite(params.cy)) throw std::invalid_argument(fn + "cx, cy must be finite");
  if (params.max_iterations < 1) throw std::invalid_argument(fn + "max_iterations must be >= 1");

  Problem pr;
  pr.p = params;
  pr.K = static_cast<int>(n_kf);
  pr.M = n_points;
  pr.N = n_obs;
  pr.idx = obs_index;
  pr.px = obs_px;
  pr.k_huber = params.huber_px / params.pixel_sigma_px;
  std::vector<Pose> T(static_cast<std::size_t>(n_kf));
  for (std::int64_t k = 0; k < n_kf; ++k) {
    const double* P = &poses[16 * k];
    for (int i = 0; i < 16; ++i)
      if (!std::isfinite(P[i])) throw std::invalid_argument(fn + "poses[" + std::to_string(k) + "] must be finite");
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) T[k].R[3 * i + j] = P[4 * i + j];
      T[k].t[i] = P[4 * i + 3];
    }
    check_rotation(T[k].R, fn + "poses[" + std::to_string(k) + "]");
  }
  std::vector<double> X(points, points + 3 * n_points);
  for (std::int64_t i = 0; i < 3 * n_points; ++i)
    if (!std::isfinite(X[i])) throw std::invalid_argument(fn + "points: row " + std::to_string(i / 3) + " is not finite");
  std::vector<std::int64_t> count(static_cast<std::size_t>(n_points) + 1, 0);
  for (std::int64_t i = 0; i < n_obs; ++i) {
    const std::int64_t kf = obs_index[2 * i], j = obs_index[2 * i + 1];
    const double* m = &obs_px[3 * i];
    const std::string row = "obs_index/obs_px: row " + std::to_string(i);
    if (kf < 0 || kf >= n_kf) throw std::invalid_argument(fn + row + ": kf index " + std::to_string(kf) + " out of range [0, K)");
    if (j < 0 || j >= n_points) throw std::invalid_argument(fn + row + ": point index " + std::to_string(j) + " out of range [0, M)");
    if (!std::isfinite(m[0]) || !std::isfinite(m[2]) || std::isinf(m[1]))
      throw std::invalid_argument(fn + row + ": uL and v must be finite, uR finite or NaN");
    if (kf > 0) ++count[j + 1];
  }
  pr.start.assign(count.size(), 0);
  for (std::size_t j = 1; j < count.size(); ++j) pr.start[j] = pr.start[j - 1] + count[j];
  pr.obs.resize(static_cast<std::size_t>(pr.start.back()));
  std::vector<std::int64_t> fill(pr.start.begin(), pr.start.end() - 1);
  for (std::int64_t i = 0; i < n_obs; ++i)
    if (obs_index[2 * i] > 0) pr.obs[fill[obs_index[2 * i + 1]]++] = i;
  if (gyro_sigma_rad) {
    for (int k = 1; k < pr.K; ++k) {
      const double s = gyro_sigma_rad[k - 1];
      if (!(s > 0.0) || std::isinf(s)) continue;  // no tie (or one without information)
      if (!gyro_R_prev_cur) throw std::invalid_argument(fn + "gyro_R_prev_cur is needed where a gyro sigma is given");
      const double* Rm = &gyro_R_prev_cur[9 * (k - 1)];
      const std::string what = "gyro_R_prev_cur[" + std::to_string(k - 1) + "]";
      for (int i = 0; i < 9; ++i)
        if (!std::isfinite(Rm[i])) throw std::invalid_argument(fn + what + " must be finite");
      check_rotation(Rm, fn + what);
      Tie tie;
      tie.k = k;
      tie.inv_sigma = 1.0 / s;
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) tie.Rm_t[3 * i + j] = Rm[3 * j + i];
      pr.ties.push_back(tie);
    }
  }

  StereoBaResult res;
  res.poses.assign(poses, poses + 16 * n_kf);
  res.points = X;
  double cost = total_cost(pr, T, X);
  res.initial_cost = res.cost = cost;

  // GTSAM's LM loop: each outer iteration linearises once and raises λ until a step passes
  // the model-fidelity test; it gives up when λ outgrows its bound or the cost stops moving.
  Normal ne;
  std::vector<double> dc, dp, X_try;
  std::vector<Pose> T_try;
  double lambda = kLambdaInitial;
  while (res.iterations < params.max_iterations) {
    linearise(pr, T, X, ne);
    const double before = cost;
    bool done = false;
    for (;;) {
      if (!solve(pr, ne, lambda, dc, dp)) return res;
      // Linearised decrease ½ (gᵀδ + λ‖δ‖²), exact for the solved damped system.
      double model = 0.0;
      for (int i = 0; i < ne.n6; ++i) model += dc[i] * (ne.gc[i] + lambda * dc[i]);
      for (std::size_t i = 0; i < dp.size(); ++i) model += dp[i] * (ne.gp[i] + lambda * dp[i]);
      model *= 0.5;
      bool success = false, stop = false;
      if (model >= 0.0) {
        retract(T, X, dc, dp, T_try, X_try);
        const double trial = total_cost(pr, T_try, X_try);
        const double change = cost - trial;
        if (model > std::numeric_limits<double>::epsilon() * ne.lin0)
          success = change / model > kMinModelFidelity;
        else  // too small a predicted change to judge the model by: GTSAM takes the step
          success = std::isfinite(trial);
        stop = std::fabs(change) < kRelativeErrorTol * cost;
        if (success) {
          T.swap(T_try);
          X.swap(X_try);
          cost = trial;
        }
      }
      if (success) {
        lambda /= kLambdaFactor;
        ++res.iterations;
        break;
      }
      if (!stop) lambda *= kLambdaFactor;
      if (stop || lambda >= kLambdaUpperBound) {
        done = true;
        break;
      }
    }
    if (done) break;
    const double decrease = before - cost;
    if (cost <= 0.0 || decrease <= kAbsoluteErrorTol || decrease <= kRelativeErrorTol * before) break;
  }

  for (int k = 0; k < pr.K; ++k) {
    double* P = &res.poses[16 * k];
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) P[4 * i + j] = T[k].R[3 * i + j];
      P[4 * i + 3] = T[k].t[i];
    }
  }
  res.points = X;
  res.cost = cost;
  res.ok = true;
  return res;
}

}  // namespace msotq
