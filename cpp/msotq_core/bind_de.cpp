#include <pybind11/stl.h>

#include <algorithm>
#include <cmath>

#include "bind_common.hpp"
#include "de.hpp"

namespace msotq {
namespace {

void read3(const ArrayD& a, double* out, const char* what) {
  if (a.ndim() != 1 || a.shape(0) != 3)
    throw std::invalid_argument(std::string(what) + ": expected a length-3 array");
  std::copy(a.data(), a.data() + 3, out);
}

MpcProblem make_problem(const ArrayD& x0, const ArrayD& ref_states, const ArrayD& ref_inputs,
                        const ArrayD& u_prev, const ArrayD& weights, const ArrayD& u_min,
                        const ArrayD& u_max, double dt_s) {
  MpcProblem p;
  require_cols(ref_states, 3, "mpc ref_states");
  require_cols(ref_inputs, 3, "mpc ref_inputs");
  if (ref_states.shape(0) != ref_inputs.shape(0))
    throw std::invalid_argument("mpc: ref_states and ref_inputs must have the same length");
  p.horizon = static_cast<int>(ref_states.shape(0));
  p.dt_s = dt_s;
  read3(x0, p.x0, "mpc x0");
  read3(u_prev, p.u_prev, "mpc u_prev");
  read3(u_min, p.u_min, "mpc u_min");
  read3(u_max, p.u_max, "mpc u_max");
  if (weights.ndim() != 1 || weights.shape(0) != 4)
    throw std::invalid_argument("mpc weights: expected (w_position, w_yaw, w_input, w_smooth)");
  p.w_position = weights.data()[0];
  p.w_yaw = weights.data()[1];
  p.w_input = weights.data()[2];
  p.w_smooth = weights.data()[3];
  p.ref_states.assign(ref_states.data(), ref_states.data() + ref_states.size());
  p.ref_inputs.assign(ref_inputs.data(), ref_inputs.data() + ref_inputs.size());
  validate(p);
  return p;
}

}  // namespace

void register_de(py::module_& m) {
  m.def(
      "mpc_cost",
      [](const ArrayD& x0, const ArrayD& ref_states, const ArrayD& ref_inputs,
         const ArrayD& u_prev, const ArrayD& weights, const ArrayD& u_min, const ArrayD& u_max,
         double dt_s, const ArrayD& u) {
        const MpcProblem p =
            make_problem(x0, ref_states, ref_inputs, u_prev, weights, u_min, u_max, dt_s);
        require_cols(u, 3, "mpc_cost u");
        if (u.shape(0) != p.horizon)
          throw std::invalid_argument("mpc_cost u: expected horizon x 3");
        return mpc_cost(p, u.data());
      },
      py::arg("x0"), py::arg("ref_states"), py::arg("ref_inputs"), py::arg("u_prev"),
      py::arg("weights"), py::arg("u_min"), py::arg("u_max"), py::arg("dt_s"), py::arg("u"),
      "Eq. 16 cost of an N x 3 input sequence under the omnidirectional model.");
  m.def(
      "mpc_polish",
      [](const ArrayD& x0, const ArrayD& ref_states, const ArrayD& ref_inputs,
         const ArrayD& u_prev, const ArrayD& weights, const ArrayD& u_min, const ArrayD& u_max,
         double dt_s, const ArrayD& u, int max_iterations) {
        const MpcProblem p =
            make_problem(x0, ref_states, ref_inputs, u_prev, weights, u_min, u_max, dt_s);
        require_cols(u, 3, "mpc_polish u");
        if (u.shape(0) != p.horizon)
          throw std::invalid_argument("mpc_polish u: expected horizon x 3");
        if (max_iterations < 0)
          throw std::invalid_argument("mpc_polish: max_iterations must be >= 0");
        std::vector<double> x(u.data(), u.data() + u.size());
        for (std::size_t d = 0; d < x.size(); ++d) {
          if (!std::isfinite(x[d])) throw std::invalid_argument("mpc_polish u: must be finite");
          x[d] = std::min(p.u_max[d % 3], std::max(p.u_min[d % 3], x[d]));
        }
        double cost = mpc_cost(p, x.data());
        const int steps = polish_gauss_newton(p, x.data(), cost, max_iterations);
        py::dict out;
        out["u"] = to_array(std::move(x), 3);
        out["cost"] = cost;
        out["steps"] = steps;
        return out;
      },
      py::arg("x0"), py::arg("ref_states"), py::arg("ref_inputs"), py::arg("u_prev"),
      py::arg("weights"), py::arg("u_min"), py::arg("u_max"), py::arg("dt_s"), py::arg("u"),
      py::arg("max_iterations"),
      "Bounded Gauss-Newton refinement of u (clipped into the bounds first) on the eq. 16 cost.");
  m.def(
      "de_solve_mpc",
      [](const ArrayD& x0, const ArrayD& ref_states, const ArrayD& ref_inputs,
         const ArrayD& u_prev, const ArrayD& weights, const ArrayD& u_min, const ArrayD& u_max,
         double dt_s, const ArrayD& init, int population, int max_generations, double f_min,
         double f_max, double crossover, const std::string& strategy, double rtol, double atol,
         double local_fraction, double local_sigma, std::uint64_t seed, bool self_adaptive,
         int polish_iterations) {
        const MpcProblem p =
            make_problem(x0, ref_states, ref_inputs, u_prev, weights, u_min, u_max, dt_s);
        require_cols(init, 3 * p.horizon, "de_solve_mpc init");
        DeOptions opt;
        opt.population = population;
        opt.max_generations = max_generations;
        opt.f_min = f_min;
        opt.f_max = f_max;
        opt.crossover = crossover;
        opt.strategy = parse_strategy(strategy);
        opt.rtol = rtol;
        opt.atol = atol;
        opt.local_fraction = local_fraction;
        opt.local_sigma = local_sigma;
        opt.seed = seed;
        opt.self_adaptive = self_adaptive;
        opt.polish_iterations = polish_iterations;
        DeResult r;
        {
          py::gil_scoped_release release;
          r = solve_mpc_de(p, opt, init.data(), static_cast<int>(init.shape(0)));
        }
        py::dict out;
        out["u"] = to_array(std::move(r.u), 3);
        out["cost"] = r.cost;
        out["generations"] = r.generations;
        out["evaluations"] = r.evaluations;
        out["converged"] = r.converged;
        out["cost_before_polish"] = r.cost_before_polish;
        out["polish_steps"] = r.polish_steps;
        return out;
      },
      py::arg("x0"), py::arg("ref_states"), py::arg("ref_inputs"), py::arg("u_prev"),
      py::arg("weights"), py::arg("u_min"), py::arg("u_max"), py::arg("dt_s"), py::arg("init"),
      py::arg("population"), py::arg("max_generations"), py::arg("f_min"), py::arg("f_max"),
      py::arg("crossover"), py::arg("strategy"), py::arg("rtol"), py::arg("atol"),
      py::arg("local_fraction"), py::arg("local_sigma"), py::arg("seed"),
      py::arg("self_adaptive") = false, py::arg("polish_iterations") = 0,
      "Differential evolution on the MPC cost; init rows seed the population. With "
      "polish_iterations > 0 the best member is then refined by bounded Gauss-Newton steps.");
}

}  // namespace msotq
