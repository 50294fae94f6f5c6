// Differential evolution for the velocity MPC (paper eqs. 14-17), with the rollout and the
// cost in C++ so that one solve fits a 10 Hz planner's budget.
#pragma once
#include <cstdint>
#include <string>
#include <vector>

namespace msotq {

// One MPC problem: horizon N, inputs u_k = (v, s, omega) in the body frame.
// The model is the omnidirectional one (s appears in both position equations):
//   x' = v cos(th) - s sin(th),  y' = v sin(th) + s cos(th),  th' = omega  (forward Euler).
struct MpcProblem {
  int horizon = 0;
  double dt_s = 0.1;
  double x0[3] = {0, 0, 0};
  std::vector<double> ref_states;  // N x 3: desired (x, y, yaw) after each step
  std::vector<double> ref_inputs;  // N x 3: desired (v, s, omega) at each step
  double u_prev[3] = {0, 0, 0};    // the command applied last, for the smoothness term
  // Weights of eq. 16: w1 on position and yaw error, w2 on the input reference, w3 on
  // input smoothness.
  double w_position = 1.0, w_yaw = 1.0, w_input = 0.5, w_smooth = 2.0;
  double u_min[3] = {0, 0, 0};
  double u_max[3] = {0, 0, 0};
};

// Throws std::invalid_argument unless the problem is well formed (finite, sizes, bounds).
void validate(const MpcProblem& p);

// The cost of eq. 16 for the N x 3 input sequence u (row-major). No bound check.
double mpc_cost(const MpcProblem& p, const double* u);

enum class DeStrategy { Rand1Bin, CurrentToBest1Bin, Best1Bin };

struct DeOptions {
  int population = 24;
  int max_generations = 300;
  double f_min = 0.5;  // mutation factor drawn per trial in [f_min, f_max] (dither)
  double f_max = 0.8;
  double crossover = 0.9;
  DeStrategy strategy = DeStrategy::CurrentToBest1Bin;
  // Stop when the population's cost spread is below atol + rtol * |best cost|.
  double rtol = 1e-6;
  double atol = 1e-10;
  // Random members beyond the given ones: this fraction is drawn around the first given
  // member (Gaussian, sigma = local_sigma x the bound range per input), the rest uniformly
  // in the bounds. Near a warm start most of the optimum's basin is close by; uniform
  // members in 3N dimensions spend generations just contracting.
  double local_fraction = 0.0;
  double local_sigma = 0.05;
  // jDE (Brest et al. 2006): each member carries its own F and CR, redrawn with
  // probability 0.1 per trial (F in [f_min, f_max], CR in [0, 1]) and inherited by a trial
  // that wins selection; `crossover` is then only every member's starting CR.
  bool self_adaptive = false;
  // After the generations, at most this many bounded Gauss-Newton steps on the best
  // member (see polish_gauss_newton); 0 keeps the result pure DE.
  int polish_iterations = 0;
  std::uint64_t seed = 1;
};

struct DeResult {
  std::vector<double> u;  // N x 3, the best member
  double cost = 0.0;
  int generations = 0;
  std::int64_t evaluations = 0;
  bool converged = false;
  double cost_before_polish = 0.0;  // the DE's own best cost
  int polish_steps = 0;             // Gauss-Newton steps accepted
};

// Minimises mpc_cost within the bounds. `init` holds n_init members (n_init x 3N,
// row-major), clipped into the bounds; the rest is random (see DeOptions::local_fraction).
DeResult solve_mpc_de(const MpcProblem& p, const DeOptions& opt, const double* init, int n_init);

// A local polish, not part of DE: projected Gauss-Newton on eq. 16 (a sum of squares)
// within the bounds. Variables at a bound whose gradient points outward are held; the
// step on the rest solves the Gauss-Newton normal equations (exact Jacobian of the
// rollout, constant Hessian of the input terms) and is halved until the cost drops.
// Deterministic and monotone: the returned cost is never above the given one. Returns
// the number of steps accepted; `u` and `cost` are updated in place.
int polish_gauss_newton(const MpcProblem& p, double* u, double& cost, int max_iterations);

DeStrategy parse_strategy(const std::string& name);

}  // namespace msotq
