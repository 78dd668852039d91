// A dense QP solved by a dual active-set method (Goldfarb-Idnani) within a wall-clock
// budget, warm started from the previous solve's active set: the solver of every compiled
// cycle. Its answer is the exact optimum of its active set; infeasible rows are certified
// (the row that cannot hold and the rows it conflicts with), and the clock is read at every
// step of the method (each O(nx^2)), so a solve stops within one step of its budget.
//
//   min 1/2 x^T H x + g^T x   subject to   A x = b,   l <= C x <= u
//
// H is block diagonal (the blocks are given once): the steps use its blocks' factors. The
// Python reference is gproj_qp/controllers/qp_problem.py (active_set_solve) and
// gproj_qp/controllers/solvers.py (its solvers, ProxQP among them).
#pragma once

#include <chrono>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include <Eigen/Core>

namespace gproj {

using Clock = std::chrono::steady_clock;

struct SolverSettings {
  int max_iter = 0;             // steps of the dual method (0: 10 (nx + rows) + 50)
  bool warm_active_set = true;  // try the previous solve's active set before the solver
  int active_set_passes = 4;    // of the active-set step (qp_problem.py: active_set_solve's passes)
};

// Outcome of BudgetedQP::solve.
enum QPOutcome {
  kQPSolved = 0,
  kQPOutOfTime = 1,  // the budget stopped it
  kQPMaxIter = 2,     // the step cap (a safeguard against cycling on rounding)
  kQPInfeasible = 3,  // the rows cannot all hold (or a row's bounds cross): conflict names them
  kQPNotConvex = 4,   // H is not positive definite, or not finite
};

class BudgetedQP {
 public:
  // nx variables, n_eq equalities, n_in inequalities; H's diagonal blocks (start, size),
  // covering 0..nx.
  BudgetedQP(int nx, int n_eq, int n_in, std::vector<std::pair<int, int>> hblocks);
  ~BudgetedQP();
  BudgetedQP(BudgetedQP&&) noexcept;
  BudgetedQP& operator=(BudgetedQP&&) noexcept;

  // Solve; the budget [s] (<= 0: none) runs from t0 (a cycle's solves share it).
  int solve(const Eigen::MatrixXd& H, const Eigen::VectorXd& g, const Eigen::MatrixXd& A, const Eigen::VectorXd& b,
            const Eigen::MatrixXd& C, const Eigen::VectorXd& l, const Eigen::VectorXd& u, const SolverSettings& set,
            Clock::time_point t0, double budget);
  // Forget the warm start (the previous active set).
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
  // when infeasible: the rows of [A; C] (k < n_eq: equality k, else inequality k - n_eq)
  // that cannot hold together, the one that could not be added first
  std::vector<int> conflict;

  struct Impl;  // opaque (qp_solve.cpp)

 private:
  std::unique_ptr<Impl> impl_;
  int nx_, n_eq_, n_in_;
};

}  // namespace gproj
