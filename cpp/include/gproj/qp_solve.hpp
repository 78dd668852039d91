// A dense QP solved with ProxQP within a wall-clock budget, warm started, its answer
// polished to the exact optimum of its active set: the solver of every compiled cycle.
//
//   min 1/2 x^T H x + g^T x   subject to   A x = b,   l <= C x <= u
//
// H is block diagonal (the blocks are given once): the active-set steps use its blocks'
// factors. The Python reference is gproj_qp/controllers/solvers.py (ProxQPSolver: the
// budgeted calls, the warm start and cold retry) and gproj_qp/controllers/qp_problem.py
// (active_set_solve, polish, elastic_check).
#pragma once

#include <chrono>
#include <functional>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include <Eigen/Core>

namespace gproj {

using Clock = std::chrono::steady_clock;

struct SolverSettings {
  double eps = 1e-9;  // ProxQP's eps_abs (eps_rel 0)
  int max_iter = 200, warm_max_iter = 50, max_iter_in = 20, chunk_iter = 1, min_outer = 3;
  bool warm_active_set = true;  // try the previous solve's active set before the solver
  int active_set_passes = 4;    // of the active-set step (qp_problem.py: active_set_solve's passes)
};

// Outcome of BudgetedQP::solve.
enum QPOutcome {
  kQPSolved = 0,
  kQPOutOfTime = 1,  // the budget stopped it (or left no time for a cold start)
  kQPMaxIter = 2,
  kQPPrimalInfeasible = 3,
  kQPDualInfeasible = 4,
};

class BudgetedQP {
 public:
  // nx variables, n_eq equalities, n_in inequalities; H's diagonal blocks (start, size),
  // covering 0..nx.
  BudgetedQP(int nx, int n_eq, int n_in, std::vector<std::pair<int, int>> hblocks);
  ~BudgetedQP();
  BudgetedQP(BudgetedQP&&) noexcept;
  BudgetedQP& operator=(BudgetedQP&&) noexcept;

  // Solve; the budget [s] (<= 0: none) runs from t0 (a cycle's solves share it): the solver
  // gets 3/4 of it, the rest is left to tell an infeasible problem from a slow one.
  int solve(const Eigen::MatrixXd& H, const Eigen::VectorXd& g, const Eigen::MatrixXd& A, const Eigen::VectorXd& b,
            const Eigen::MatrixXd& C, const Eigen::VectorXd& l, const Eigen::VectorXd& u, const SolverSettings& set,
            Clock::time_point t0, double budget);
  // Forget every warm start (the solver's and the active set's).
  void reset();

  int nx() const { return nx_; }
  int n_eq() const { return n_eq_; }
  int n_in() const { return n_in_; }

  // results of the last solve
  Eigen::VectorXd x;       // the solution (when solved)
  Eigen::VectorXi active;  // per inequality row: -1 at its lower bound, +1 at its upper, 2 both, 0
  Eigen::VectorXd row_val;  // C x
  int iterations = 0, n_active = 0;
  bool polished = false;              // x is the exact optimum of its active set
  bool solved_by_active_set = false;  // the previous active set was still optimal: no solver ran
  double solve_time = 0.0;            // [s]
  double outer_time = -1.0;           // [s] per outer iteration: the largest measured, decaying 10 % a call

  struct Impl;  // opaque (qp_solve.cpp)

 private:
  std::unique_ptr<Impl> impl_;
  int nx_, n_eq_, n_in_;
};

// min 1/2 ||s||^2 + mu/2 ||x||^2 subject to l <= C x + s <= u (rows of C scaled to unit
// norm): 1 if the least-squares violation is not zero (rows lists the rows that conflict,
// named by label), 0 if it is, -1 if undecided (no convergence, or past t0 + budget).
int elastic_check(const Eigen::MatrixXd& C, const Eigen::VectorXd& l, const Eigen::VectorXd& u, Clock::time_point t0,
                  double budget, const std::function<std::string(int)>& label, std::string& rows);

}  // namespace gproj
