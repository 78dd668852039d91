// gproj_qp._core: the thin binding of the compiled core. It converts arrays once and holds
// no logic; shapes are checked here, values (finiteness, ranges) by the Python callers
// (gproj_qp/core.py) and by the core itself.
#include <cmath>
#include <cstring>
#include <stdexcept>
#include <string>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/pair.h>
#include <nanobind/stl/shared_ptr.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>
#include <pinocchio/config.hpp>
#include <pinocchio/multibody.hpp>

#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>

#include "gproj/controller.hpp"
#include "gproj/model_terms.hpp"
#include "gproj/wholebody.hpp"
#include "gproj/projector.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace {

using In = nb::ndarray<const double, nb::c_contig, nb::device::cpu>;
using Out = nb::ndarray<double, nb::c_contig, nb::device::cpu>;
using View = nb::ndarray<nb::numpy, double>;
using IView = nb::ndarray<nb::numpy, int>;

void need(const In& a, std::initializer_list<size_t> shape, const char* name) {
  bool ok = a.ndim() == shape.size();
  size_t k = 0;
  for (size_t s : shape) ok = ok && a.shape(k++) == s;
  if (!ok) throw nb::value_error((std::string(name) + ": unexpected shape").c_str());
}

void need_out(const Out& a, std::initializer_list<size_t> shape, const char* name) {
  bool ok = a.ndim() == shape.size();
  size_t k = 0;
  for (size_t s : shape) ok = ok && a.shape(k++) == s;
  if (!ok) throw nb::value_error((std::string(name) + ": unexpected shape").c_str());
}

// A cycle's q or dq of the wrong size or type: raised as the module's ArgumentShapeError
// (a ValueError) or ArgumentTypeError (a TypeError), so that Controller.compute can hand
// such inputs straight to the core and tell its own checks from every other error.
struct ArgumentShape : std::runtime_error {
  using std::runtime_error::runtime_error;
};
struct ArgumentType : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// A cycle's 1-D float64 input of n entries: a numpy array's own data when it is one of
// aligned, C-contiguous, native float64 (numpy's C API: tens of nanoseconds), else read
// through the buffer protocol when the object exports a C-contiguous float64 one, else
// refused as ArgumentType (the Python caller checks and converts it: lists, other dtypes).
// nanobind's ndarray import asks __dlpack__ first, which costs a few tenths of a
// microsecond an argument on a cycle of a few microseconds.
class VecIn {
 public:
  VecIn(nb::handle h, size_t n, const char* name) {
    if (PyArray_Check(h.ptr())) {
      PyArrayObject* a = reinterpret_cast<PyArrayObject*>(h.ptr());
      if (PyArray_TYPE(a) == NPY_DOUBLE && PyArray_ISCARRAY_RO(a) && PyArray_ISNOTSWAPPED(a)) {
        if (PyArray_NDIM(a) != 1 || (size_t)PyArray_DIM(a, 0) != n)
          throw ArgumentShape(std::string(name) + ": unexpected shape (expected " + std::to_string(n) + " entries)");
        data_ = static_cast<const double*>(PyArray_DATA(a));
        return;
      }
    }
    if (PyObject_GetBuffer(h.ptr(), &view_, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) == 0) {
      held_ = true;
      const char* f = view_.format;
      const bool prefixed = f != nullptr && (f[0] == '<' || f[0] == '=' || f[0] == '@');
      const bool is_double = f != nullptr && f[prefixed ? 1 : 0] == 'd' && f[prefixed ? 2 : 1] == '\0';
      if (view_.ndim == 1 && view_.itemsize == 8 && is_double) {
        if ((size_t)view_.shape[0] != n) {
          release();
          throw ArgumentShape(std::string(name) + ": unexpected shape (expected " + std::to_string(n) + " entries)");
        }
        data_ = static_cast<const double*>(view_.buf);
        return;
      }
      release();  // another type or layout
    } else {
      PyErr_Clear();
    }
    // anything else (lists, other dtypes, None): the caller checks and converts it
    // (Controller._checked_state refuses what is not real numbers: a complex or boolean
    // array would convert without a word here)
    throw ArgumentType(std::string(name) + ": expected a 1-D float64 array of " + std::to_string(n) + " entries");
  }
  VecIn(const VecIn&) = delete;
  VecIn& operator=(const VecIn&) = delete;
  ~VecIn() { release(); }
  const double* data() const { return data_; }

 private:
  void release() {
    if (held_) PyBuffer_Release(&view_);
    held_ = false;
  }
  Py_buffer view_{};
  bool held_ = false;
  const double* data_ = nullptr;
};

// A new numpy array holding a copy of v (the cycle's results: the caller's own, whatever
// the next cycle writes).
nb::object fresh_copy(const gproj::Vec& v) {
  npy_intp dim = (npy_intp)v.size();
  PyObject* a = PyArray_SimpleNew(1, &dim, NPY_DOUBLE);
  if (a == nullptr) throw nb::python_error();
  if (dim > 0) std::memcpy(PyArray_DATA(reinterpret_cast<PyArrayObject*>(a)), v.data(), sizeof(double) * (size_t)dim);
  return nb::steal(a);
}

template <typename T>
View view(T& self, double* data, std::initializer_list<size_t> shape) {
  return View(data, shape, nb::find(&self));
}

template <typename T>
View vec_view(T& self, Eigen::VectorXd& x) {
  return View(x.data(), {(size_t)x.size()}, nb::find(&self));
}

// A fixed-base cycle's result object (gproj_qp.controllers.base.ControlResult), made here
// for the outcomes that give a torque (code 0: no QP, or no constraint binding; 1: the QP
// solved) with the attributes ControlResult._compiled and the backend's _compiled_result set
// in Python (which still make the results of the other outcomes and of a floating base):
// the object as object.__new__ makes it, its torque a new array, its status, its copy of
// the results' buffer with its layout (_flat), and per code the backend's extras. Made in
// C++: a few hundred nanoseconds less per cycle than the same steps in the interpreter.
struct ResultMaker {
  nb::object cls, lay, rows, extra;
  size_t tau_offset = 0, tau_size = 0;
  nb::object status[2], dev[2];  // per code 0, 1; dev None: _dev_src left at its default
  nb::object label_fn;           // code 1, when not None: _info = True, _label_fn = label_fn
};

PyObject* interned(const char* s) {
  PyObject* u = PyUnicode_InternFromString(s);
  if (u == nullptr) throw nb::python_error();
  return u;  // kept for the module's lifetime
}

void set(PyObject* obj, PyObject* name, PyObject* value) {
  if (PyObject_SetAttr(obj, name, value) != 0) throw nb::python_error();
}

nb::object make_result(const ResultMaker& mk, const gproj::Vec& out, int code) {
  static PyObject* const empty = PyTuple_New(0);
  static PyObject* const s_tau = interned("tau");
  static PyObject* const s_status = interned("status");
  static PyObject* const s_flat = interned("_flat");
  static PyObject* const s_dev = interned("_dev_src");
  static PyObject* const s_info = interned("_info");
  static PyObject* const s_label = interned("_label_fn");
  if (mk.tau_offset + mk.tau_size > (size_t)out.size())
    throw ArgumentShape("ResultMaker: its torque lies outside this cycle's results (" +
                        std::to_string(mk.tau_offset + mk.tau_size) + " > " + std::to_string(out.size()) + " entries)");
  PyTypeObject* tp = reinterpret_cast<PyTypeObject*>(mk.cls.ptr());
  nb::object res = nb::steal(PyBaseObject_Type.tp_new(tp, empty, nullptr));
  if (!res.is_valid()) throw nb::python_error();
  npy_intp dim = (npy_intp)mk.tau_size;
  nb::object tau = nb::steal(PyArray_SimpleNew(1, &dim, NPY_DOUBLE));
  if (!tau.is_valid()) throw nb::python_error();
  std::memcpy(PyArray_DATA(reinterpret_cast<PyArrayObject*>(tau.ptr())), out.data() + mk.tau_offset,
              sizeof(double) * mk.tau_size);
  nb::object buf = fresh_copy(out);
  nb::object flat = nb::steal(PyTuple_Pack(4, buf.ptr(), mk.lay.ptr(), mk.rows.ptr(), mk.extra.ptr()));
  if (!flat.is_valid()) throw nb::python_error();
  set(res.ptr(), s_tau, tau.ptr());
  set(res.ptr(), s_status, mk.status[code].ptr());
  set(res.ptr(), s_flat, flat.ptr());
  if (!mk.dev[code].is_none()) set(res.ptr(), s_dev, mk.dev[code].ptr());
  if (code == 1 && !mk.label_fn.is_none()) {
    set(res.ptr(), s_info, Py_True);
    set(res.ptr(), s_label, mk.label_fn.ptr());
  }
  return res;
}

nb::list layout_list(const std::vector<gproj::Controller::Slot>& slots) {
  nb::list out;
  for (const auto& sl : slots) out.append(nb::make_tuple(sl.name, sl.offset, sl.size));
  return out;
}

// what both compiled cycles take from Python: the tasks' gains and targets
template <typename C, typename Cls>
void bind_task_setters(Cls& cls) {
  cls.def(
         "set_gains",
         [](C& c, int i, const In& kp, const In& kd, nb::object kpa, nb::object kda, const In& ff) {
           if (i < 0 || i >= c.nt()) throw nb::index_error("task index out of range");
           const size_t d = (size_t)c.task_dim(i);  // the task's rows: every gain d x d, ff d
           need(ff, {d}, "ff");
           need(kp, {d, d}, "kp");
           need(kd, {d, d}, "kd");
           const bool accel = !kpa.is_none() && !kda.is_none();
           In a, b;
           if (accel) {
             a = nb::cast<In>(kpa);
             b = nb::cast<In>(kda);
             need(a, {d, d}, "accel_kp");
             need(b, {d, d}, "accel_kd");
           }
           c.set_gains(i, kp.data(), kd.data(), accel ? a.data() : nullptr, accel ? b.data() : nullptr, ff.data(),
                       accel);
         },
         "i"_a, "kp"_a, "kd"_a, "accel_kp"_a.none(), "accel_kd"_a.none(), "ff"_a)
      .def(
          "set_target",
          [](C& c, int i, nb::handle p, nb::handle v, nb::handle a) {  // each cycle for a user's trajectory
            if (i < 0 || i >= c.nt()) throw nb::index_error("task index out of range");
            const size_t k = c.timeline.p[(size_t)i].size();  // the task's target size
            const VecIn pi(p, k, "target p"), vi(v, k, "target v"), ai(a, k, "target a");
            c.set_target(i, pi.data(), vi.data(), ai.data());
          },
          "i"_a, "p"_a, "v"_a, "a"_a)
      .def(
          "set_rotation",
          [](C& c, int i, const In& R) {
            if (i < 0 || i >= c.nt()) throw nb::index_error("task index out of range");
            need(R, {3, 3}, "rotation");
            c.set_rotation(i, R.data());
          },
          "i"_a, "R"_a)
      .def("set_weight", &C::set_weight, "i"_a, "w"_a, "Task i's scalar weight (the next cycle uses it)")
      .def("reset", &C::reset)
      .def_prop_rw("budget", &C::budget, &C::set_budget, "The cycle's wall-clock budget [s] (<= 0: none).");
}

}  // namespace

NB_MODULE(_core, m) {
  m.doc() = "gproj_qp's compiled core (Pinocchio, the generalized projector kernel, its dual active-set QP solver)";
  m.attr("PINOCCHIO_VERSION") = PINOCCHIO_VERSION;
#ifdef GPROJ_QP_VERSION
  m.attr("CORE_VERSION") = GPROJ_QP_VERSION;
#else
  m.attr("CORE_VERSION") = "unknown";
#endif
  m.attr("BUILD_TYPE") = GPROJ_BUILD_TYPE;
  if (_import_array() < 0) throw nb::python_error();  // numpy's C API (its headers' version checked)
  nb::exception<ArgumentShape>(m, "ArgumentShapeError", PyExc_ValueError);
  nb::exception<ArgumentType>(m, "ArgumentTypeError", PyExc_TypeError);

  nb::class_<gproj::Model>(m, "Model")
      .def_prop_ro("nq", [](const gproj::Model& mo) { return mo.nq; })
      .def_prop_ro("nv", [](const gproj::Model& mo) { return mo.nv; })
      .def_prop_ro("nframes", [](const gproj::Model& mo) { return (int)mo.nframes; })
      .def_prop_ro("gravity", [](const gproj::Model& mo) { return Eigen::Vector3d(mo.gravity.linear()); });
  m.def("load_model", &gproj::model_from_string, "text"_a, "A model serialised by pinocchio.Model.saveToString().");
  m.def(
      "nonlinear_effects",
      [](const gproj::Model& mo, const In& q, const In& v) {
        need(q, {(size_t)mo.nq}, "q");
        need(v, {(size_t)mo.nv}, "v");
        bool fast = false;
        gproj::Vec h = gproj::nonlinear_effects_after_crba(mo, Eigen::Map<const gproj::Vec>(q.data(), mo.nq),
                                                           Eigen::Map<const gproj::Vec>(v.data(), mo.nv), &fast);
        return nb::make_tuple(h, fast);
      },
      "model"_a, "q"_a, "v"_a,
      "h(q, v) [N m] as the cycles compute it (after the world-convention CRBA), and whether it came from "
      "their own passes (True) or pinocchio::nonLinearEffects (a joint type they do not serve)");

  // ---------------------------------------------------------------- projector kernel
  nb::class_<gproj::ProjectorKernel>(m, "ProjectorKernel")
      .def(nb::init<const std::vector<int>&, int, double, double, double>(), "block_sizes"_a, "n"_a, "rtol"_a,
           "zero_tol"_a, "band"_a)
      .def_prop_ro("m", &gproj::ProjectorKernel::m)
      .def_prop_ro("n", &gproj::ProjectorKernel::n)
      .def_prop_ro("nt", &gproj::ProjectorKernel::nt)
      .def(
          "stack_projectors",
          [](gproj::ProjectorKernel& k, const In& J, const In& alpha, Out& P) {
            need(J, {(size_t)k.m(), (size_t)k.n()}, "J");
            need(alpha, {(size_t)k.nt(), (size_t)k.nt()}, "alpha");
            need_out(P, {(size_t)k.nt(), (size_t)k.n(), (size_t)k.n()}, "out");  // (the GIL kept: see Controller.step)
            k.stack_projectors(J.data(), alpha.data(), P.data());
          },
          "J"_a, "alpha"_a, "out"_a)
      .def(
          "block_nullspaces",
          [](gproj::ProjectorKernel& k, const In& J, Out& N) {
            need(J, {(size_t)k.m(), (size_t)k.n()}, "J");
            need_out(N, {(size_t)k.nt(), (size_t)k.n(), (size_t)k.n()}, "out");
            k.block_nullspaces(J.data(), N.data());
          },
          "J"_a, "out"_a)
      .def(
          "block_svd",
          [](gproj::ProjectorKernel& k, const In& J, Out& S, Out& V) {
            need(J, {(size_t)k.m(), (size_t)k.n()}, "J");
            need_out(S, {(size_t)k.m()}, "S");
            need_out(V, {(size_t)k.m(), (size_t)k.n()}, "V");
            k.block_svd(J.data(), S.data(), V.data());
          },
          "J"_a, "S"_a, "V"_a);
  m.def(
      "generalized_projector",
      [](const In& J, const In& w, double rtol, double zero_tol, double band, Out& P) {
        if (J.ndim() != 2) throw nb::value_error("J must be 2-D");
        const size_t mm = J.shape(0), n = J.shape(1);
        need(w, {mm}, "weights");
        need_out(P, {n, n}, "out");
        gproj::generalized_projector(J.data(), w.data(), (int)mm, (int)n, rtol, zero_tol, band, P.data());
      },
      "J"_a, "weights"_a, "rtol"_a, "zero_tol"_a, "band"_a, "out"_a);

  // ---------------------------------------------------------------- dense kernels
  // the eigendecomposition of a symmetric matrix in one thread (Eigen's): numpy's LAPACK
  // (OpenBLAS, threaded) took 5.9 to 15 ms for a 29 x 29 one on the 2-core machine while
  // another process ran, 114 us in one thread
  m.def(
      "sym_eig",
      [](const In& A, Out& w, Out& V) {
        if (A.ndim() != 2 || A.shape(0) != A.shape(1)) throw nb::value_error("A must be square");
        const size_t n = A.shape(0);
        need_out(w, {n}, "w");
        need_out(V, {n, n}, "V");
        using RowMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
        const Eigen::Map<const RowMat> a(A.data(), (Eigen::Index)n, (Eigen::Index)n);
        Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(Eigen::MatrixXd(a), Eigen::ComputeEigenvectors);
        if (es.info() != Eigen::Success) throw nb::value_error("sym_eig: no convergence");
        Eigen::Map<Eigen::VectorXd>(w.data(), (Eigen::Index)n) = es.eigenvalues();
        Eigen::Map<RowMat>(V.data(), (Eigen::Index)n, (Eigen::Index)n) = es.eigenvectors();
      },
      "A"_a, "w"_a, "V"_a,
      "Eigenvalues (ascending) into w and eigenvectors (columns) into V of a symmetric matrix (its lower "
      "triangle read).");

  // the rows of a positive semi-definite S that depend on the others: Eigen's LDLT (pivoting
  // on the largest remaining diagonal) meets pivots at or below rel times its first (the
  // compiled solver's active-set step uses the same test; qp_problem.py its reference)
  m.def(
      "dependent_rows",
      [](const In& S, double rel) {
        if (S.ndim() != 2 || S.shape(0) != S.shape(1)) throw nb::value_error("S must be square");
        const Eigen::Index n = (Eigen::Index)S.shape(0);
        std::vector<int> out;
        if (n < 2) return out;
        using RowMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
        const Eigen::LDLT<Eigen::MatrixXd> ldlt(Eigen::MatrixXd(Eigen::Map<const RowMat>(S.data(), n, n)));
        const Eigen::VectorXd D = ldlt.vectorD();
        const double d0 = std::fabs(D[0]);
        const Eigen::PermutationMatrix<Eigen::Dynamic, Eigen::Dynamic, int> P(ldlt.transpositionsP());
        for (Eigen::Index a = 0; a < n; ++a) {
          const int k = P.indices()[a];
          if (k > 0 && std::fabs(D[k]) <= rel * d0) out.push_back((int)a);
        }
        return out;
      },
      "S"_a, "rel"_a);

  // ---------------------------------------------------------------- controller
  nb::class_<gproj::TaskSpec>(m, "TaskSpec")
      .def(nb::init<>())
      .def_rw("type", &gproj::TaskSpec::type)
      .def_rw("frame", &gproj::TaskSpec::frame)
      .def_rw("rows", &gproj::TaskSpec::rows)
      .def_rw("q_rows", &gproj::TaskSpec::q_rows)
      .def_rw("weight", &gproj::TaskSpec::weight);

  nb::class_<gproj::UserConstraint>(m, "UserConstraint")
      .def(nb::init<>())
      .def_rw("name", &gproj::UserConstraint::name)
      .def_rw("on", &gproj::UserConstraint::on)
      .def_rw("E", &gproj::UserConstraint::E)
      .def_rw("lower", &gproj::UserConstraint::lower)
      .def_rw("upper", &gproj::UserConstraint::upper);

  nb::class_<gproj::Options>(m, "Options")
      .def(nb::init<>())
      .def_rw("mode", &gproj::Options::mode)
      .def_rw("rtol", &gproj::Options::rtol)
      .def_rw("zero_tol", &gproj::Options::zero_tol)
      .def_rw("band", &gproj::Options::band)
      .def_rw("torque_limits", &gproj::Options::torque_limits)
      .def_rw("tau_limit", &gproj::Options::tau_limit)
      .def_rw("bounds", &gproj::Options::bounds)
      .def_rw("bound_position", &gproj::Options::bound_position)
      .def_rw("bound_velocity", &gproj::Options::bound_velocity)
      .def_rw("bound_damped", &gproj::Options::bound_damped)
      .def_rw("q_min", &gproj::Options::q_min)
      .def_rw("q_max", &gproj::Options::q_max)
      .def_rw("v_max", &gproj::Options::v_max)
      .def_rw("a_max", &gproj::Options::a_max)
      .def_rw("bound_dt", &gproj::Options::bound_dt)
      .def_rw("bound_w", &gproj::Options::bound_w)
      .def_rw("bound_tau_v", &gproj::Options::bound_tau_v)
      .def_rw("damping", &gproj::Options::damping)
      .def_rw("control_dt", &gproj::Options::control_dt)
      .def_rw("implicit_damping", &gproj::Options::implicit_damping)
      .def_rw("priority_weight_ratio", &gproj::Options::priority_weight_ratio)
      .def_rw("nullspace_regularisation", &gproj::Options::nullspace_regularisation)
      .def_rw("singularity_band", &gproj::Options::singularity_band)
      .def_rw("wrench_regularisation", &gproj::Options::wrench_regularisation)
      .def_rw("slack_weight", &gproj::Options::slack_weight)
      .def_rw("constraints", &gproj::Options::constraints)
      .def_rw("regularisation", &gproj::Options::regularisation)
      .def_rw("force_regularisation", &gproj::Options::force_regularisation)
      .def_rw("release_weight", &gproj::Options::release_weight)
      .def_rw("mass", &gproj::Options::mass)
      .def_rw("mass_estimate", &gproj::Options::mass_estimate)
      .def_rw("mass_estimate_time_constant", &gproj::Options::mass_estimate_time_constant)
      .def_rw("skip_solve_when_feasible", &gproj::Options::skip_solve_when_feasible)
      .def_rw("warm_active_set", &gproj::Options::warm_active_set)
      .def_rw("max_iter", &gproj::Options::max_iter)
      .def_rw("plausible_q_lo", &gproj::Options::plausible_q_lo)
      .def_rw("plausible_q_hi", &gproj::Options::plausible_q_hi)
      .def_rw("plausible_v_abs", &gproj::Options::plausible_v_abs)
      .def_rw("plausible_quaternion_tol", &gproj::Options::plausible_quaternion_tol)
      .def_rw("plausible_base_p", &gproj::Options::plausible_base_p)
      .def_rw("plausible_base_v", &gproj::Options::plausible_base_v)
      .def_rw("budget", &gproj::Options::budget);

  using TL = gproj::Timeline;
  nb::class_<TL>(m, "Timeline")
      .def_prop_ro("nt", &TL::nt)
      .def_prop_ro("nc", &TL::nc)
      .def_prop_ro("transitions", &TL::transitions)
      .def(
          "set_priority",
          [](TL& tl, const In& initial) {
            need(initial, {(size_t)tl.nt(), (size_t)tl.nt()}, "initial");
            tl.set_priority(initial.data());
          },
          "initial"_a)
      .def(
          "add_transition",
          [](TL& tl, double t1, double t2, const In& start, const In& end) {
            need(start, {(size_t)tl.nt(), (size_t)tl.nt()}, "start");
            need(end, {(size_t)tl.nt(), (size_t)tl.nt()}, "end");
            tl.add_transition(t1, t2, start.data(), end.data());
          },
          "t1"_a, "t2"_a, "start"_a, "end"_a)
      .def("set_contact", &TL::set_contact, "k"_a, "initial"_a, "t1"_a, "t2"_a, "target"_a)
      .def("set_path", &TL::set_path, "i"_a, "kind"_a, "points"_a, "times"_a)
      .def("path_kind", &TL::path_kind, "i"_a)
      .def("evaluate", &TL::evaluate, "t"_a, "lag"_a = 0.0)
      .def_prop_ro("alpha", [](TL& tl) { return View(tl.alpha.data(), {(size_t)tl.nt(), (size_t)tl.nt()}, nb::find(&tl)); },
                   nb::rv_policy::reference_internal)
      .def_prop_ro("s", [](TL& tl) { return View(tl.s.data(), {(size_t)tl.nc()}, nb::find(&tl)); },
                   nb::rv_policy::reference_internal)
      .def_prop_ro("engaging", [](TL& tl) { return View(tl.engaging.data(), {(size_t)tl.nc()}, nb::find(&tl)); },
                   nb::rv_policy::reference_internal)
      .def(
          "target",
          [](TL& tl, int i) {
            if (i < 0 || i >= tl.nt()) throw nb::index_error("task index out of range");
            return nb::make_tuple(gproj::Vec(Eigen::Map<gproj::Vec>(tl.p[i].data(), (Eigen::Index)tl.p[i].size())),
                                  gproj::Vec(Eigen::Map<gproj::Vec>(tl.v[i].data(), (Eigen::Index)tl.v[i].size())),
                                  gproj::Vec(Eigen::Map<gproj::Vec>(tl.a[i].data(), (Eigen::Index)tl.a[i].size())));
          },
          "i"_a);
  m.def("transition_profile", &gproj::transition_profile, "t"_a, "t1"_a, "t2"_a);

  using C = gproj::Controller;
  nb::class_<ResultMaker>(m, "ResultMaker")
      .def(
          "__init__",
          [](ResultMaker* mk, nb::handle cls, nb::object lay, nb::object rows, nb::object extra, size_t tau_offset,
             size_t tau_size, nb::object status0, nb::object status1, nb::object dev0, nb::object dev1,
             nb::object label_fn) {
            if (!PyType_Check(cls.ptr())) throw nb::type_error("cls: expected a class");
            new (mk) ResultMaker();
            mk->cls = nb::borrow(cls);
            mk->lay = std::move(lay);
            mk->rows = std::move(rows);
            mk->extra = std::move(extra);
            mk->tau_offset = tau_offset;
            mk->tau_size = tau_size;
            mk->status[0] = std::move(status0);
            mk->status[1] = std::move(status1);
            mk->dev[0] = std::move(dev0);
            mk->dev[1] = std::move(dev1);
            mk->label_fn = std::move(label_fn);
          },
          "cls"_a, "layout"_a, "rows"_a, "extra"_a.none(), "tau_offset"_a, "tau_size"_a, "status0"_a, "status1"_a,
          "dev0"_a.none(), "dev1"_a.none(), "label_fn"_a.none(),
          "How step_result makes a cycle's result (see ControlResult._compiled)");

  nb::class_<C> ctrl(m, "Controller");
  ctrl
      .def(nb::init<std::shared_ptr<gproj::Model>, std::vector<gproj::TaskSpec>, gproj::Options>(), "model"_a,
           "tasks"_a, "options"_a)
      .def_prop_ro("nv", &C::nv)
      .def_prop_ro("m", &C::m)
      .def_prop_ro("nt", &C::nt)
      .def_prop_ro("nx", &C::nx)
      .def_prop_ro("n_in", &C::n_in);
  bind_task_setters<C>(ctrl);
  ctrl.def_prop_rw("skip_solve_when_feasible", &C::skip_solve, &C::set_skip_solve,
                   "Whether a cycle whose unconstrained optimum meets every limit skips the solver.")
      .def(
          "step",
          [](C& c, const In& q, const In& v, const In& alpha) {
            need(v, {(size_t)c.nv()}, "dq");
            need(alpha, {(size_t)c.nt(), (size_t)c.nt()}, "alpha");
            need(q, {(size_t)c.nv()}, "q");  // a fixed base: nq == nv
            // the GIL is kept: a cycle of microseconds that let another thread take it
            // would wait up to the interpreter's switch interval (5 ms) to get it back
            return c.step(q.data(), v.data(), alpha.data());
          },
          "q"_a, "v"_a, "alpha"_a)
      .def(
          "step_at",
          [](C& c, nb::handle q, nb::handle v, double t) {
            const VecIn qi(q, (size_t)c.nv(), "q");  // a fixed base: nq == nv
            const VecIn vi(v, (size_t)c.nv(), "dq");
            return c.step_at(qi.data(), vi.data(), t);
          },
          "q"_a.none(), "v"_a.none(), "t"_a)
      .def(
          "step_out",
          [](C& c, nb::handle q, nb::handle v, double t) {
            const VecIn qi(q, (size_t)c.nv(), "q");
            const VecIn vi(v, (size_t)c.nv(), "dq");
            const int code = c.step_at(qi.data(), vi.data(), t);
            return nb::make_tuple(code, fresh_copy(c.out));
          },
          "q"_a.none(), "v"_a.none(), "t"_a, "step_at, and a copy of the results' buffer: (code, out)")
      .def(
          "step_result",
          [](C& c, nb::handle q, nb::handle v, double t, const ResultMaker& mk) -> nb::object {
            const VecIn qi(q, (size_t)c.nv(), "q");
            const VecIn vi(v, (size_t)c.nv(), "dq");
            const int code = c.step_at(qi.data(), vi.data(), t);
            if (code == 0 || code == 1) return make_result(mk, c.out, code);
            return nb::make_tuple(code, fresh_copy(c.out));
          },
          "q"_a.none(), "v"_a.none(), "t"_a, "maker"_a,
          "step_at, and the cycle's result made by maker when it gave a torque (code 0 or 1), else (code, out) "
          "as step_out")
      .def_prop_ro("timeline", [](C& c) -> gproj::Timeline& { return c.timeline; }, nb::rv_policy::reference_internal)
      .def_prop_ro("out", [](C& c) { return vec_view(c, c.out); }, nb::rv_policy::reference_internal)
      .def_prop_ro("layout", [](C& c) { return layout_list(c.layout()); })
      .def_prop_ro("tau", [](C& c) { return view(c, c.tau.data(), {(size_t)c.tau.size()}); }, nb::rv_policy::reference_internal)
      .def_prop_ro("ddq", [](C& c) { return view(c, c.ddq.data(), {(size_t)c.ddq.size()}); }, nb::rv_policy::reference_internal)
      .def_prop_ro("safe_tau", [](C& c) { return view(c, c.safe_tau.data(), {(size_t)c.safe_tau.size()}); },
                   nb::rv_policy::reference_internal)
      .def_prop_ro("gravity", [](C& c) { return view(c, c.gravity.data(), {(size_t)c.gravity.size()}); },
                   nb::rv_policy::reference_internal)
      .def_prop_ro("E", [](C& c) { return view(c, c.E.data(), {(size_t)c.E.size()}); }, nb::rv_policy::reference_internal)
      .def_prop_ro("dE", [](C& c) { return view(c, c.dE.data(), {(size_t)c.dE.size()}); }, nb::rv_policy::reference_internal)
      .def_prop_ro("W", [](C& c) { return view(c, c.W.data(), {(size_t)c.W.size()}); }, nb::rv_policy::reference_internal)
      .def_prop_ro("Y", [](C& c) { return view(c, c.Y.data(), {(size_t)c.Y.size()}); }, nb::rv_policy::reference_internal)
      .def_prop_ro("W0", [](C& c) { return view(c, c.W0.data(), {(size_t)c.W0.size()}); }, nb::rv_policy::reference_internal)
      .def_prop_ro("Y0", [](C& c) { return view(c, c.Y0.data(), {(size_t)c.Y0.size()}); }, nb::rv_policy::reference_internal)
      .def_prop_ro("x", [](C& c) { return view(c, c.x.data(), {(size_t)c.x.size()}); }, nb::rv_policy::reference_internal)
      .def_prop_ro("active", [](C& c) { return IView(c.active.data(), {(size_t)c.active.size()}, nb::find(&c)); },
                   nb::rv_policy::reference_internal)
      .def_prop_ro("projectors",
                   [](C& c) {
                     return View(const_cast<double*>(c.projectors().data()),
                                 {(size_t)c.nt(), (size_t)c.nv(), (size_t)c.nv()}, nb::find(&c));
                   },
                   nb::rv_policy::reference_internal)
      .def_prop_ro("jacobian",
                   [](C& c) {
                     return View(const_cast<double*>(c.jacobian().data()), {(size_t)c.m(), (size_t)c.nv()},
                                 nb::find(&c));
                   },
                   nb::rv_policy::reference_internal)
      .def_prop_ro("qp_H", [](C& c) { return gproj::Mat(c.qp_H()); })
      .def_prop_ro("qp_g", [](C& c) { return gproj::Vec(c.qp_g()); })
      .def_prop_ro("qp_C", [](C& c) { return gproj::Mat(c.qp_C()); })
      .def_prop_ro("qp_l", [](C& c) { return gproj::Vec(c.qp_l()); })
      .def_prop_ro("qp_u", [](C& c) { return gproj::Vec(c.qp_u()); })
      .def_ro("iterations", &C::iterations)
      .def_ro("n_active", &C::n_active)
      .def_ro("solves", &C::solves)
      .def_ro("solved_by_active_set", &C::solved_by_active_set)
      .def_ro("solve_time", &C::solve_time)
      .def_ro("cycle_time", &C::cycle_time)
      .def_prop_ro("q_in", [](C& c) { return gproj::Vec(c.q_in()); })
      .def_prop_ro("q_safe", [](C& c) { return gproj::Vec(c.q_safe()); })
      .def_prop_ro("v_in", [](C& c) { return gproj::Vec(c.v_in()); })
      .def_prop_ro("nle", [](C& c) { return gproj::Vec(c.nonlinear_effects()); }, "h = C v + g [N m] of the last step (QP)")
      .def_prop_ro("stage_times",
                   [](C& c) { return gproj::Vec(Eigen::Map<const gproj::Vec>(c.stage_times.data(), 6)); })
      .def_ro("status", &C::status)
      .def_ro("message", &C::message);

  // ---------------------------------------------------------------- the QP solver
  // The cycles' dual active-set solver on a QP of the caller's (the Python path's solver
  // "gi", gproj_qp/controllers/solvers.py): arrays checked against the sizes it was made with.
  using QP = gproj::BudgetedQP;
  nb::class_<QP>(m, "DenseQP")
      .def(
          "__init__",
          [](QP* self, int nx, int n_eq, int n_in, std::vector<std::pair<int, int>> blocks) {
            if (nx < 1 || n_eq < 0 || n_in < 0) throw nb::value_error("DenseQP: need nx >= 1, n_eq >= 0, n_in >= 0");
            int next = 0;
            for (const auto& b : blocks) {
              if (b.first != next || b.second < 1) throw nb::value_error("DenseQP: blocks must tile 0..nx in order");
              next += b.second;
            }
            if (next != nx) throw nb::value_error("DenseQP: blocks must tile 0..nx in order");
            new (self) QP(nx, n_eq, n_in, std::move(blocks));
          },
          "nx"_a, "n_eq"_a, "n_in"_a, "blocks"_a,
          "A solver of QPs of nx variables, n_eq equalities, n_in inequalities; H's diagonal blocks (start, size)")
      .def(
          "solve",
          [](QP& qp, const In& H, const In& g, const In& A, const In& b, const In& C, const In& l, const In& u,
             double budget, int max_iter) {
            const size_t nx = (size_t)qp.nx(), ne = (size_t)qp.n_eq(), ni = (size_t)qp.n_in();
            need(H, {nx, nx}, "H");
            need(g, {nx}, "g");
            need(A, {ne, nx}, "A");
            need(b, {ne}, "b");
            need(C, {ni, nx}, "C");
            need(l, {ni}, "l");
            need(u, {ni}, "u");
            using RM = Eigen::Map<const gproj::RowMat>;
            using VM = Eigen::Map<const gproj::Vec>;
            const gproj::Mat Hm = RM(H.data(), (long)nx, (long)nx), Am = RM(A.data(), (long)ne, (long)nx),
                             Cm = RM(C.data(), (long)ni, (long)nx);
            gproj::SolverSettings set;
            set.warm_active_set = false;  // the callers try the previous active set themselves
            set.max_iter = max_iter;
            const int out = qp.solve(Hm, VM(g.data(), (long)nx), Am, VM(b.data(), (long)ne), Cm, VM(l.data(), (long)ni),
                                     VM(u.data(), (long)ni), set, gproj::Clock::now(), budget);
            return out;
          },
          "H"_a, "g"_a, "A"_a, "b"_a, "C"_a, "l"_a, "u"_a, "budget"_a, "max_iter"_a = 0,
          "Solve (budget [s] from the call, <= 0: none; max_iter: cap on the steps, 0: automatic): 0 solved, 1 out "
          "of time, 2 step cap, 3 infeasible, 4 H not positive definite")
      .def("reset", &QP::reset)
      .def_prop_ro("x", [](QP& qp) { return gproj::Vec(qp.x); })
      .def_prop_ro("active", [](QP& qp) { return Eigen::VectorXi(qp.active); })
      .def_ro("iterations", &QP::iterations)
      .def_ro("solve_time", &QP::solve_time)
      .def_ro("solved_by_active_set", &QP::solved_by_active_set)
      .def_ro("conflict", &QP::conflict);

  // ---------------------------------------------------------------- floating base
  nb::class_<gproj::ContactSpec>(m, "ContactSpec")
      .def(nb::init<>())
      .def_rw("frame", &gproj::ContactSpec::frame)
      .def_rw("kind", &gproj::ContactSpec::kind)
      .def_rw("points", &gproj::ContactSpec::points)
      .def_rw("mu", &gproj::ContactSpec::mu)
      .def_rw("f_max", &gproj::ContactSpec::f_max)
      .def_rw("name", &gproj::ContactSpec::name);

  using WB = gproj::WholeBody;
  nb::class_<WB> wb(m, "WholeBody");
  wb.def(nb::init<std::shared_ptr<gproj::Model>, std::vector<gproj::TaskSpec>, std::vector<gproj::ContactSpec>,
                  gproj::Options>(),
         "model"_a, "tasks"_a, "contacts"_a, "options"_a)
      .def_prop_ro("nv", &WB::nv)
      .def_prop_ro("nq", &WB::nq)
      .def_prop_ro("n_act", &WB::n_act)
      .def_prop_ro("m", &WB::m)
      .def_prop_ro("nt", &WB::nt)
      .def_prop_ro("nc", &WB::nc)
      .def_prop_ro("nf", &WB::nf)
      .def_prop_ro("n_in", &WB::n_in);
  bind_task_setters<WB>(wb);
  wb.def("observe_loads", &WB::observe_loads, "total"_a,
         "The contacts' measured normal loads this cycle, summed [N] (mass_estimate 2)")
      .def_prop_rw("mass_scale", &WB::mass_scale, &WB::set_mass_scale,
                   "The estimate of the plant's mass over the model's (set: mass_estimate off only)");
  wb.def(
        "step",
        [](WB& c, const In& q, const In& v, const In& alpha, const In& s, const In& engaging) {
          need(q, {(size_t)c.nq()}, "q");
          need(v, {(size_t)c.nv()}, "dq");
          need(alpha, {(size_t)c.nt(), (size_t)c.nt()}, "alpha");
          need(s, {(size_t)c.nc()}, "s");
          need(engaging, {(size_t)c.nc()}, "engaging");
          // (the GIL kept, as in Controller.step)
          return c.step(q.data(), v.data(), alpha.data(), s.data(), engaging.data());
        },
        "q"_a, "v"_a, "alpha"_a, "s"_a, "engaging"_a)
      .def(
          "step_at",
          [](WB& c, nb::handle q, nb::handle v, double t, double lag) {
            const VecIn qi(q, (size_t)c.nq(), "q");
            const VecIn vi(v, (size_t)c.nv(), "dq");
            return c.step_at(qi.data(), vi.data(), t, lag);
          },
          "q"_a.none(), "v"_a.none(), "t"_a, "lag"_a)
      .def(
          "step_out",
          [](WB& c, nb::handle q, nb::handle v, double t, double lag) {
            const VecIn qi(q, (size_t)c.nq(), "q");
            const VecIn vi(v, (size_t)c.nv(), "dq");
            const int code = c.step_at(qi.data(), vi.data(), t, lag);
            return nb::make_tuple(code, fresh_copy(c.out));
          },
          "q"_a.none(), "v"_a.none(), "t"_a, "lag"_a, "step_at, and a copy of the results' buffer: (code, out)")
      .def_prop_ro("timeline", [](WB& c) -> gproj::Timeline& { return c.timeline; }, nb::rv_policy::reference_internal)
      .def_prop_ro("out", [](WB& c) { return vec_view(c, c.out); }, nb::rv_policy::reference_internal)
      .def_prop_ro("layout", [](WB& c) { return layout_list(c.layout()); })
      .def_prop_ro("tau", [](WB& c) { return vec_view(c, c.tau); }, nb::rv_policy::reference_internal)
      .def_prop_ro("ddq", [](WB& c) { return vec_view(c, c.ddq); }, nb::rv_policy::reference_internal)
      .def_prop_ro("forces", [](WB& c) { return vec_view(c, c.forces); }, nb::rv_policy::reference_internal)
      .def_prop_ro("E", [](WB& c) { return vec_view(c, c.E); }, nb::rv_policy::reference_internal)
      .def_prop_ro("dE", [](WB& c) { return vec_view(c, c.dE); }, nb::rv_policy::reference_internal)
      .def_prop_ro("W", [](WB& c) { return vec_view(c, c.W); }, nb::rv_policy::reference_internal)
      .def_prop_ro("active", [](WB& c) { return IView(c.active.data(), {(size_t)c.active.size()}, nb::find(&c)); },
                   nb::rv_policy::reference_internal)
      .def_prop_ro("projectors",
                   [](WB& c) {
                     return View(const_cast<double*>(c.projectors().data()),
                                 {(size_t)c.nt(), (size_t)c.nv(), (size_t)c.nv()}, nb::find(&c));
                   },
                   nb::rv_policy::reference_internal)
      .def_prop_ro("jacobian",
                   [](WB& c) {
                     return View(const_cast<double*>(c.jacobian().data()), {(size_t)c.m(), (size_t)c.nv()},
                                 nb::find(&c));
                   },
                   nb::rv_policy::reference_internal)
      .def_prop_ro("qp_H", [](WB& c) { return gproj::Mat(c.qp_H()); })
      .def_prop_ro("qp_g", [](WB& c) { return gproj::Vec(c.qp_g()); })
      .def_prop_ro("qp_A", [](WB& c) { return gproj::Mat(c.qp_A()); })
      .def_prop_ro("qp_b", [](WB& c) { return gproj::Vec(c.qp_b()); })
      .def_prop_ro("qp_C", [](WB& c) { return gproj::Mat(c.qp_C()); })
      .def_prop_ro("qp_l", [](WB& c) { return gproj::Vec(c.qp_l()); })
      .def_prop_ro("qp_u", [](WB& c) { return gproj::Vec(c.qp_u()); })
      .def_ro("iterations", &WB::iterations)
      .def_ro("n_active", &WB::n_active)
      .def_ro("solves", &WB::solves)
      .def_ro("ends", &WB::ends)
      .def_ro("polished", &WB::polished)
      .def_ro("solved_by_active_set", &WB::solved_by_active_set)
      .def_ro("solve_time", &WB::solve_time)
      .def_ro("cycle_time", &WB::cycle_time)
      .def_prop_ro("stage_times",
                   [](WB& c) { return gproj::Vec(Eigen::Map<const gproj::Vec>(c.stage_times.data(), 6)); })
      .def_prop_ro("q_in", [](WB& c) { return gproj::Vec(c.q_in()); })
      .def_prop_ro("v_in", [](WB& c) { return gproj::Vec(c.v_in()); })
      .def_prop_ro("nle", [](WB& c) { return gproj::Vec(c.nonlinear_effects()); }, "h = C v + g of the last step")
      .def_ro("status", &WB::status)
      .def_ro("message", &WB::message);

  m.attr("UNCONSTRAINED") = (int)gproj::kUnconstrained;
  m.attr("SOLVED") = (int)gproj::kSolved;
  m.attr("LIMITED") = (int)gproj::kLimited;
  m.attr("NON_FINITE_STATE") = (int)gproj::kNonFiniteState;
  m.attr("NON_FINITE_COMMAND") = (int)gproj::kNonFiniteCommand;
  m.attr("NOT_POSITIVE_DEFINITE") = (int)gproj::kNotPositiveDefinite;
  m.attr("SOLVER_FAILED") = (int)gproj::kSolverFailed;
  m.attr("IMPLAUSIBLE_STATE") = (int)gproj::kImplausibleState;
}
