#include "de.hpp"

#include "cholesky.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

namespace msotq {
namespace {

// xoshiro256** (Blackman & Vigna): fast and good enough for DE's sampling.
class Rng {
 public:
  explicit Rng(std::uint64_t seed) {
    std::uint64_t z = seed;
    for (auto& si : s_) si = splitmix(z);
  }
  std::uint64_t next() {
    const std::uint64_t result = rotl(s_[1] * 5, 7) * 9;
    const std::uint64_t t = s_[1] << 17;
    s_[2] ^= s_[0];
    s_[3] ^= s_[1];
    s_[1] ^= s_[2];
    s_[0] ^= s_[3];
    s_[2] ^= t;
    s_[3] = rotl(s_[3], 45);
    return result;
  }
  double uniform() { return static_cast<double>(next() >> 11) * 0x1.0p-53; }
  int below(int n) { return static_cast<int>(uniform() * n); }
  double normal() {  // Box-Muller; DE draws few normals (initialisation only)
    const double u1 = 1.0 - uniform(), u2 = uniform();
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(6.283185307179586 * u2);
  }

 private:
  static std::uint64_t rotl(std::uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
  static std::uint64_t splitmix(std::uint64_t& z) {
    z += 0x9e3779b97f4a7c15ULL;
    std::uint64_t r = z;
    r = (r ^ (r >> 30)) * 0xbf58476d1ce4e5b9ULL;
    r = (r ^ (r >> 27)) * 0x94d049bb133111ebULL;
    return r ^ (r >> 31);
  }
  std::uint64_t s_[4];
};

constexpr double kTwoPi = 6.283185307179586476925286766559;
constexpr double kPi = 0.5 * kTwoPi;

// Angle into [-pi, pi]: nearbyint keeps it branch-free and exact to rounding.
double wrap_angle(double a) {
  const double turns = a / kTwoPi;
  return a - kTwoPi * static_cast<double>(static_cast<long long>(turns + (turns >= 0 ? 0.5 : -0.5)));
}

// cos and sin of a yaw increment. Increments are small (|omega dt| <= 0.15 rad with the
// default bounds), where a short Taylor series is exact to ~1e-13 (with the a^8 and a^9
// terms kept) and several times cheaper than the libm calls; larger ones use libm.
inline void small_sincos(double a, double& c, double& s) {
  if (std::abs(a) > 0.16) {
    c = std::cos(a);
    s = std::sin(a);
    return;
  }
  // |a| <= 0.16: the first omitted terms, a^8/8! and a^9/9!, are below 1.1e-11 and 2e-13.
  const double a2 = a * a;
  c = 1.0 + a2 * (-1.0 / 2 + a2 * (1.0 / 24 + a2 * (-1.0 / 720 + a2 * (1.0 / 40320))));
  s = a * (1.0 + a2 * (-1.0 / 6 + a2 * (1.0 / 120 + a2 * (-1.0 / 5040 + a2 * (1.0 / 362880)))));
}

bool all_finite(const double* a, std::size_t n) {
  for (std::size_t i = 0; i < n; ++i)
    if (!std::isfinite(a[i])) return false;
  return true;
}

}  // namespace

void validate(const MpcProblem& p) {
  if (p.horizon < 1) throw std::invalid_argument("mpc problem: horizon must be >= 1");
  if (!(p.dt_s > 0.0) || !std::isfinite(p.dt_s))
    throw std::invalid_argument("mpc problem: dt_s must be finite and > 0");
  const std::size_t n3 = static_cast<std::size_t>(p.horizon) * 3;
  if (p.ref_states.size() != n3 || p.ref_inputs.size() != n3)
    throw std::invalid_argument("mpc problem: ref_states and ref_inputs must be horizon x 3");
  if (!all_finite(p.x0, 3) || !all_finite(p.u_prev, 3) ||
      !all_finite(p.ref_states.data(), n3) || !all_finite(p.ref_inputs.data(), n3))
    throw std::invalid_argument("mpc problem: state, references and previous input must be finite");
  const double w[4] = {p.w_position, p.w_yaw, p.w_input, p.w_smooth};
  for (double wi : w)
    if (!(wi >= 0.0) || !std::isfinite(wi))
      throw std::invalid_argument("mpc problem: weights must be finite and >= 0");
  for (int j = 0; j < 3; ++j)
    if (!std::isfinite(p.u_min[j]) || !std::isfinite(p.u_max[j]) || !(p.u_min[j] <= p.u_max[j]))
      throw std::invalid_argument("mpc problem: bounds must be finite with u_min <= u_max");
}

double mpc_cost(const MpcProblem& p, const double* u) {
  const int n = p.horizon;
  // Input terms first: they do not depend on the rollout, and with an accumulator per
  // input they do not form one long chain of dependent additions.
  double ji[3] = {0, 0, 0}, js[3] = {0, 0, 0};
  for (int j = 0; j < 3; ++j) {
    const double sj = u[j] - p.u_prev[j];
    js[j] = sj * sj;
  }
  for (int k = 0; k < n; ++k) {
    const double* uk = u + 3 * k;
    const double* ur = p.ref_inputs.data() + 3 * k;
    for (int j = 0; j < 3; ++j) {
      const double dj = uk[j] - ur[j];
      ji[j] += dj * dj;
      if (k > 0) {
        const double sj = uk[j] - uk[j - 3];
        js[j] += sj * sj;
      }
    }
  }
  double x = p.x0[0], y = p.x0[1], th = p.x0[2];
  // The heading's cos/sin are carried by rotation (angle addition), one small sincos a step.
  double c = std::cos(th), s = std::sin(th);
  double j_state = 0.0, j_yaw = 0.0;
  const double dt = p.dt_s;
  for (int k = 0; k < n; ++k) {
    const double* uk = u + 3 * k;
    x += dt * (uk[0] * c - uk[1] * s);
    y += dt * (uk[0] * s + uk[1] * c);
    const double dth = dt * uk[2];
    th += dth;
    double cd, sd;
    small_sincos(dth, cd, sd);
    const double c_next = c * cd - s * sd;
    s = s * cd + c * sd;
    c = c_next;
    const double* r = p.ref_states.data() + 3 * k;
    const double ex = x - r[0], ey = y - r[1];
    double eth = th - r[2];
    if (eth > kPi || eth < -kPi) eth = wrap_angle(eth);  // rare: references are unwrapped
    j_state += ex * ex + ey * ey;
    j_yaw += eth * eth;
  }
  return p.w_position * j_state + p.w_yaw * j_yaw + p.w_input * (ji[0] + ji[1] + ji[2]) +
         p.w_smooth * (js[0] + js[1] + js[2]);
}

namespace {

// Solve the n x n SPD system A x = b (A overwritten by its factor). False when A is not
// positive definite to working precision.
bool cholesky_solve(double* a, double* b, int n) {
  if (!cholesky(n, a)) return false;
  chol_solve(n, a, b);
  return true;
}

}  // namespace

int polish_gauss_newton(const MpcProblem& p, double* u, double& cost, int max_iterations) {
  const int n = p.horizon, dim = 3 * n;
  const double dt = p.dt_s;
  // Tracking residuals r (3N: x, y, yaw after each step) and their Jacobian J (3N x dim).
  std::vector<double> J(static_cast<std::size_t>(dim) * dim), r(dim), xs(n), ys(n), H(static_cast<std::size_t>(dim) * dim),
      g(dim), step(dim), trial(dim), Hf, gf;
  std::vector<int> free_idx;
  const double w_state[3] = {p.w_position, p.w_position, p.w_yaw};
  int accepted = 0;
  for (int it = 0; it < max_iterations; ++it) {
    // Rollout, keeping the heading each input was applied at.
    double x = p.x0[0], y = p.x0[1], th = p.x0[2];
    std::fill(J.begin(), J.end(), 0.0);
    for (int k = 0; k < n; ++k) {
      const double* uk = u + 3 * k;
      const double c = std::cos(th), sn = std::sin(th);
      // d(x, y)_{m+1} / d(v_k, s_k) for every m >= k
      for (int m = k; m < n; ++m) {
        J[(0 * n + m) * dim + 3 * k + 0] = dt * c;
        J[(0 * n + m) * dim + 3 * k + 1] = -dt * sn;
        J[(1 * n + m) * dim + 3 * k + 0] = dt * sn;
        J[(1 * n + m) * dim + 3 * k + 1] = dt * c;
        J[(2 * n + m) * dim + 3 * k + 2] = dt;  // yaw_{m+1} / omega_k
      }
      x += dt * (uk[0] * c - uk[1] * sn);
      y += dt * (uk[0] * sn + uk[1] * c);
      th += dt * uk[2];
      xs[k] = x;
      ys[k] = y;
      const double* ref = p.ref_states.data() + 3 * k;
      r[0 * n + k] = x - ref[0];
      r[1 * n + k] = y - ref[1];
      r[2 * n + k] = wrap_angle(th - ref[2]);
    }
    // omega_k turns every later step: d x_{m+1} / d omega_k = -dt (y_{m+1} - y_{k+1}), and
    // d y_{m+1} / d omega_k = dt (x_{m+1} - x_{k+1}), for m > k.
    for (int k = 0; k < n; ++k)
      for (int m = k + 1; m < n; ++m) {
        J[(0 * n + m) * dim + 3 * k + 2] = -dt * (ys[m] - ys[k]);
        J[(1 * n + m) * dim + 3 * k + 2] = dt * (xs[m] - xs[k]);
      }
    // Half the gradient and the Gauss-Newton Hessian: J^T W r and J^T W J (rows scaled by
    // sqrt(w), accumulated row by row over J's lower-triangular pattern), plus the exact
    // terms of the quadratic input-reference and smoothness costs.
    std::fill(H.begin(), H.end(), 0.0);
    std::fill(g.begin(), g.end(), 0.0);
    for (int q = 0; q < dim; ++q) {
      const double sw = std::sqrt(w_state[q / n]);
      double* jq = &J[static_cast<std::size_t>(q) * dim];
      const int cols = 3 * (q % n + 1);  // step m = q % n depends on inputs 0..m only
      const double rq = sw * r[q];
      for (int a = 0; a < cols; ++a) jq[a] *= sw;
      for (int a = 0; a < cols; ++a) {
        const double ja = jq[a];
        if (ja == 0.0) continue;
        g[a] += ja * rq;
        double* ha = &H[static_cast<std::size_t>(a) * dim];
        for (int b = 0; b <= a; ++b) ha[b] += ja * jq[b];
      }
    }
    for (int a = 0; a < dim; ++a)
      for (int b = 0; b < a; ++b) H[b * dim + a] = H[a * dim + b];
    for (int a = 0; a < dim; ++a) {
      const int j = a % 3, k = a / 3;
      const double prev = k == 0 ? p.u_prev[j] : u[a - 3];
      g[a] += p.w_input * (u[a] - p.ref_inputs[a]) + p.w_smooth * (u[a] - prev);
      H[a * dim + a] += p.w_input + p.w_smooth;
      if (k + 1 < n) {
        g[a] -= p.w_smooth * (u[a + 3] - u[a]);
        H[a * dim + a] += p.w_smooth;
        H[a * dim + a + 3] -= p.w_smooth;
        H[(a + 3) * dim + a] -= p.w_smooth;
      }
    }
    // Hold variables on a bound that the gradient pushes outward.
    free_idx.clear();
    for (int a = 0; a < dim; ++a) {
      const int j = a % 3;
      const double span = 1e-9 * (1.0 + p.u_max[j] - p.u_min[j]);
      const bool at_lo = u[a] <= p.u_min[j] + span && g[a] > 0.0;
      const bool at_hi = u[a] >= p.u_max[j] - span && g[a] < 0.0;
      if (!at_lo && !at_hi) free_idx.push_back(a);
    }
    const int nf = static_cast<int>(free_idx.size());
    if (nf == 0) break;
    Hf.assign(static_cast<std::size_t>(nf) * nf, 0.0);
    gf.assign(nf, 0.0);
    double trace = 0.0;
    for (int a = 0; a < nf; ++a) trace += H[free_idx[a] * dim + free_idx[a]];
    const double damping = 1e-10 * (trace / nf + 1e-12);  // keeps a singular system solvable
    for (int a = 0; a < nf; ++a) {
      gf[a] = -g[free_idx[a]];
      for (int b = 0; b < nf; ++b) Hf[a * nf + b] = H[free_idx[a] * dim + free_idx[b]];
      Hf[a * nf + a] += damping;
    }
    if (!cholesky_solve(Hf.data(), gf.data(), nf)) break;
    std::fill(step.begin(), step.end(), 0.0);
    for (int a = 0; a < nf; ++a) step[free_idx[a]] = gf[a];
    // Backtrack on the true cost along the projected step.
    bool improved = false;
    double alpha = 1.0;
    for (int ls = 0; ls < 6 && !improved; ++ls, alpha *= 0.5) {
      for (int a = 0; a < dim; ++a) {
        const int j = a % 3;
        trial[a] = std::min(p.u_max[j], std::max(p.u_min[j], u[a] + alpha * step[a]));
      }
      const double ct = mpc_cost(p, trial.data());
      if (ct < cost) {
        const double gain = cost - ct;
        std::copy(trial.begin(), trial.end(), u);
        cost = ct;
        improved = true;
        ++accepted;
        if (gain <= 1e-12 * (1.0 + cost)) return accepted;  // converged
      }
    }
    if (!improved) break;
  }
  return accepted;
}

DeStrategy parse_strategy(const std::string& name) {
  if (name == "rand1bin") return DeStrategy::Rand1Bin;
  if (name == "currenttobest1bin") return DeStrategy::CurrentToBest1Bin;
  if (name == "best1bin") return DeStrategy::Best1Bin;
  throw std::invalid_argument(
      "de strategy: expected 'rand1bin', 'currenttobest1bin' or 'best1bin', got '" + name + "'");
}

DeResult solve_mpc_de(const MpcProblem& p, const DeOptions& opt, const double* init, int n_init) {
  validate(p);
  if (opt.population < 4) throw std::invalid_argument("de: population must be >= 4");
  if (opt.max_generations < 0) throw std::invalid_argument("de: max_generations must be >= 0");
  if (!(opt.f_min > 0.0) || !(opt.f_max >= opt.f_min) || !(opt.f_max <= 2.0))
    throw std::invalid_argument("de: need 0 < f_min <= f_max <= 2");
  if (!(opt.crossover >= 0.0 && opt.crossover <= 1.0))
    throw std::invalid_argument("de: crossover must be in [0, 1]");
  if (n_init < 0 || n_init > opt.population)
    throw std::invalid_argument("de: n_init must be in [0, population]");
  if (!(opt.local_fraction >= 0.0 && opt.local_fraction <= 1.0) || !(opt.local_sigma >= 0.0))
    throw std::invalid_argument("de: need local_fraction in [0, 1] and local_sigma >= 0");
  if (opt.polish_iterations < 0) throw std::invalid_argument("de: polish_iterations must be >= 0");

  const int dim = 3 * p.horizon;
  const int np = opt.population;
  double lo[3], hi[3];
  for (int j = 0; j < 3; ++j) lo[j] = p.u_min[j], hi[j] = p.u_max[j];

  Rng rng(opt.seed);
  std::vector<double> pop(static_cast<std::size_t>(np) * dim), cost(np);
  const int n_local = n_init > 0 ? static_cast<int>(std::lround(opt.local_fraction * (np - n_init))) : 0;
  for (int i = 0; i < np; ++i) {
    double* m = &pop[static_cast<std::size_t>(i) * dim];
    for (int d = 0; d < dim; ++d) {
      const int j = d % 3;
      double v;
      if (i < n_init) {
        v = init[static_cast<std::size_t>(i) * dim + d];
        if (!std::isfinite(v)) throw std::invalid_argument("de: initial members must be finite");
      } else if (i < n_init + n_local) {
        v = pop[d] + opt.local_sigma * (hi[j] - lo[j]) * rng.normal();
      } else {
        v = lo[j] + rng.uniform() * (hi[j] - lo[j]);
      }
      m[d] = std::min(hi[j], std::max(lo[j], v));
    }
    cost[i] = mpc_cost(p, m);
  }
  std::int64_t evals = np;
  int best = static_cast<int>(std::min_element(cost.begin(), cost.end()) - cost.begin());

  std::vector<double> trial(dim);
  // jDE's per-member control parameters (constant when not self-adaptive).
  std::vector<double> f_of(np, 0.5 * (opt.f_min + opt.f_max)), cr_of(np, opt.crossover);
  constexpr double kRedraw = 0.1;  // jDE's tau_1 = tau_2
  DeResult res;
  int gen = 0;
  for (; gen < opt.max_generations; ++gen) {
    double cmin = cost[best], cmax = cost[best];
    for (double c : cost) cmax = std::max(cmax, c);
    if (cmax - cmin <= opt.atol + opt.rtol * std::abs(cmin)) {
      res.converged = true;
      break;
    }
    for (int i = 0; i < np; ++i) {
      int r1, r2, r3;
      do r1 = rng.below(np); while (r1 == i);
      do r2 = rng.below(np); while (r2 == i || r2 == r1);
      do r3 = rng.below(np); while (r3 == i || r3 == r1 || r3 == r2);
      double f, cr = opt.crossover;
      if (opt.self_adaptive) {
        f = rng.uniform() < kRedraw ? opt.f_min + rng.uniform() * (opt.f_max - opt.f_min) : f_of[i];
        cr = rng.uniform() < kRedraw ? rng.uniform() : cr_of[i];
      } else {
        f = opt.f_min + rng.uniform() * (opt.f_max - opt.f_min);  // dither
      }
      const double* xi = &pop[static_cast<std::size_t>(i) * dim];
      const double* a = &pop[static_cast<std::size_t>(r1) * dim];
      const double* b = &pop[static_cast<std::size_t>(r2) * dim];
      const double* c = &pop[static_cast<std::size_t>(r3) * dim];
      const double* xb = &pop[static_cast<std::size_t>(best) * dim];
      const int jrand = rng.below(dim);
      for (int d = 0, j = 0; d < dim; ++d, j = (j == 2 ? 0 : j + 1)) {  // j = d % 3 without a division
        if (d != jrand && rng.uniform() >= cr) {
          trial[d] = xi[d];
          continue;
        }
        double v;
        switch (opt.strategy) {
          case DeStrategy::Rand1Bin: v = a[d] + f * (b[d] - c[d]); break;
          case DeStrategy::Best1Bin: v = xb[d] + f * (a[d] - b[d]); break;
          default: v = xi[d] + f * (xb[d] - xi[d]) + f * (a[d] - b[d]); break;
        }
        // Out of bounds: go halfway from the parent to the violated bound, which keeps
        // the search near a constrained optimum instead of piling members on the bound.
        if (v < lo[j]) v = 0.5 * (xi[d] + lo[j]);
        if (v > hi[j]) v = 0.5 * (xi[d] + hi[j]);
        trial[d] = v;
      }
      const double ct = mpc_cost(p, trial.data());
      ++evals;
      // Immediate update: a better trial joins the population at once (faster than
      // SciPy's deferred mode for a scalar cost, the same selection rule).
      if (ct <= cost[i]) {
        std::copy(trial.begin(), trial.end(), pop.begin() + static_cast<std::ptrdiff_t>(i) * dim);
        cost[i] = ct;
        f_of[i] = f;
        cr_of[i] = cr;
        if (ct < cost[best]) best = i;
      }
    }
  }
  res.u.assign(pop.begin() + static_cast<std::ptrdiff_t>(best) * dim,
               pop.begin() + static_cast<std::ptrdiff_t>(best + 1) * dim);
  res.cost = cost[best];
  res.cost_before_polish = res.cost;
  if (opt.polish_iterations > 0)
    res.polish_steps = polish_gauss_newton(p, res.u.data(), res.cost, opt.polish_iterations);
  res.generations = gen;
  res.evaluations = evals;
  return res;
}

}  // namespace msotq
