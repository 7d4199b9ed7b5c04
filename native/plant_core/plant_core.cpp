// par4_sim._plant_core: the simulator's hot path (par4_sim.model.Integrator.advance with
// par4_control.dynamics.ClosedChainModel.close_at / accelerations) in C++, on the pin wheel's own
// Pinocchio (libpinocchio_default, the same constraintDynamics the Python binding calls).
//
// It is a line-by-line transcription of the Python reference: the same operations in the same
// order on IEEE doubles (no -ffast-math, no FMA contraction, libm's sin/cos/atan2/asin/tanh, exact
// remainder), so both paths give bit-identical states (test/test_plant_core.py holds them equal).
// Where the Python code raises (ValueError, ZeroDivisionError, a math domain error) this returns the
// same kind of status, so that the Integrator takes the same branch. Change both or neither.
//
// The Pinocchio model comes from Python as Model.saveToString() (one source of truth: the model is
// built once, in par4_control.dynamics); the 5 point constraints are rebuilt from their joints and
// placements. The plain CPython C API: no binding library to install or compile.
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <deque>
#include <exception>
#include <string>
#include <vector>

#include <pinocchio/algorithm/constrained-dynamics.hpp>
#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/model.hpp>
#include <pinocchio/serialization/model.hpp>

#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>

extern "C" {
#include <numpy/random/bitgen.h>
double random_standard_normal(bitgen_t* bitgen_state);  // numpy/random/lib/libnpyrandom.a
}

namespace {

namespace pin = pinocchio;
constexpr int N_ACT = 4;
constexpr int NV = 19;
constexpr double TWO_PI = 2 * 3.141592653589793;  // 2 * math.pi: exact

enum Status { OK = 0, FAIL = 1, VALUE = 2, ARITH = 3 };  // FAIL: close_from's False

using ConstraintModels = std::vector<pin::RigidConstraintModel>;
using ConstraintDatas = std::vector<pin::RigidConstraintData>;

struct Closure {  // kinematics.close_pose's answer
  double pose[4];
  double st, ct;
  double w[4][3];
  double rows[4][4];
  double elbows[4][8];  // ax, ay, az, s, c, ux, uy, uh
};

// Python's min / max of a list: the first extreme element by < (resp. >).
inline double pymin4(const double* v) {
  double m = v[0];
  for (int i = 1; i < 4; ++i)
    if (v[i] < m) m = v[i];
  return m;
}
inline double pymax4(const double* v) {
  double m = v[0];
  for (int i = 1; i < 4; ++i)
    if (v[i] > m) m = v[i];
  return m;
}
// max(0.0, x) and min/max with a constant as Python evaluates them (second argument wins if larger).
inline double pymax(double a, double b) { return b > a ? b : a; }
inline double pymin(double a, double b) { return b < a ? b : a; }

// dynamics._contact
inline double contact(double x, double v, double lo, double hi, double k, double c) {
  if (x > hi) return -pymax(0.0, k * (x - hi) + c * v);
  if (x < lo) return pymax(0.0, k * (lo - x) - c * v);
  return 0.0;
}

// kinematics._solve4: Gauss elimination with partial pivoting; false where it returns None.
bool solve4(const double a[4][4], const double b[4], double x[4]) {
  double m[4][5];
  for (int r = 0; r < 4; ++r) {
    for (int k = 0; k < 4; ++k) m[r][k] = a[r][k];
    m[r][4] = b[r];
  }
  int order[4] = {0, 1, 2, 3};  // rows are swapped by index, as the Python swaps list references
  for (int col = 0; col < 4; ++col) {
    int piv = col;
    for (int r = col + 1; r < 4; ++r)
      if (std::fabs(m[order[r]][col]) > std::fabs(m[order[piv]][col])) piv = r;
    if (!(std::fabs(m[order[piv]][col]) > 1e-300)) return false;
    std::swap(order[col], order[piv]);
    const double* pr = m[order[col]];
    for (int r = col + 1; r < 4; ++r) {
      double* row = m[order[r]];
      double f = row[col] / pr[col];
      for (int k = col + 1; k < 5; ++k) row[k] -= f * pr[k];
    }
  }
  for (int r = 3; r >= 0; --r) {
    const double* row = m[order[r]];
    double acc = row[4];
    for (int k = r + 1; k < 4; ++k) acc -= row[k] * x[k];
    x[r] = acc / row[r];
  }
  return true;
}

// kinematics._inv4: the same elimination on [A | I], then one back substitution per column.
bool inv4(const double a[4][4], double out[4][4]) {
  double m[4][8];
  for (int r = 0; r < 4; ++r) {
    for (int k = 0; k < 4; ++k) {
      m[r][k] = a[r][k];
      m[r][4 + k] = r == k ? 1.0 : 0.0;
    }
  }
  int order[4] = {0, 1, 2, 3};
  for (int col = 0; col < 4; ++col) {
    int piv = col;
    for (int r = col + 1; r < 4; ++r)
      if (std::fabs(m[order[r]][col]) > std::fabs(m[order[piv]][col])) piv = r;
    if (!(std::fabs(m[order[piv]][col]) > 1e-300)) return false;
    std::swap(order[col], order[piv]);
    const double* pr = m[order[col]];
    for (int r = col + 1; r < 4; ++r) {
      double* row = m[order[r]];
      double f = row[col] / pr[col];
      for (int k = col + 1; k < 8; ++k) row[k] -= f * pr[k];
    }
  }
  for (int j = 0; j < 4; ++j) {
    for (int r = 3; r >= 0; --r) {
      const double* row = m[order[r]];
      double acc = row[4 + j];
      for (int k = r + 1; k < 4; ++k) acc -= row[k] * out[k][j];
      out[r][j] = acc / row[r];
    }
  }
  return true;
}

// ---- the drive chain (par4_sim.drives.SimBackend), for its compiled path ---------------------

// Python's round(x) of a float, as the float Python then computes with: round-half-even (nearbyint
// in the default rounding mode), and an int, which has no sign of zero; + 0.0 turns nearbyint's
// -0.0 (of -0.3, say) into that 0.0 (the bags compare bytes).
inline double pyround(double x) { return std::nearbyint(x) + 0.0; }

struct Dac {  // DriveParams._dac
  long long half = 1;
  double fs = 0, step = 1, tpv = 1, lo = 0, hi = 0;
};

// dac_codes + code_torque of a finite command: min(max(round(min(max(t / tpv, -fs), fs) / step),
// -half), half - 1) * step * tpv, as Python evaluates it; clipped where t is outside [lo, hi].
void condition4(const Dac& d, const double t[4], double out[4], bool clipped[4]) {
  for (int i = 0; i < 4; ++i) {
    const double v = pymin(pymax(t[i] / d.tpv, -d.fs), d.fs);
    double c = pyround(v / d.step);
    if (c < (double)-d.half) c = (double)-d.half;
    if (c > (double)(d.half - 1)) c = (double)(d.half - 1);
    out[i] = c * d.step * d.tpv;
    clipped[i] = t[i] < d.lo || t[i] > d.hi;
  }
}

// SimBackend._sense: 4 standard normals, then 4 uniforms from the numpy Generator's BitGenerator
// (numpy's own random_standard_normal), the encoder's quantisation and the speed estimate over the
// last internal step. The counts are integers below 2^53, so their difference is exact as doubles.
void sense4(bitgen_t* bg, const double qt[4], const double qp[4], const double qo[4], double std_, double p,
            double step, double h, double q[4], double qd[4]) {
  double noise[4], draw[4];
  for (int i = 0; i < 4; ++i) noise[i] = random_standard_normal(bg);
  for (int i = 0; i < 4; ++i) draw[i] = bg->next_double(bg->state);
  for (int i = 0; i < 4; ++i) {
    const bool dropped = draw[i] < p;
    q[i] = dropped ? qo[i] : pyround((qt[i] + std_ * noise[i]) / step) * step;
    qd[i] = dropped ? 0.0 : (pyround(qt[i] / step) - pyround(qp[i] / step)) * step / h;
  }
}

// SimBackend's per-period state and settings on its compiled path (drive_* methods of Core).
struct Drive {
  bool ready = false;
  long timeout = 0, n_steps = 1;  // drive.command_timeout_periods, internal_steps
  double h = 1, enc = 1;  // internal step (the integrator's and the speed estimate's), encoder step
  Dac dac;
  size_t cap = 1;  // the history's maxlen
  long delay = 0;  // transport + fault delay, periods
  bool has_alpha = false, has_wrench = false;
  double alpha[4] = {}, wrench[4] = {}, noise = 0, dropout = 0;
  bool has_cmd = false, clipped[4] = {};
  double cmd[4] = {};
  long stale = 0;
  std::deque<std::array<double, 8>> history;  // (output, clipped as 0/1) of the previous periods, newest last
  double effort[4] = {}, q_read[4] = {}, qd_read[4] = {};
  bool saturated[4] = {};

  void push(const double out[4], const bool sat[4]) {
    std::array<double, 8> e;
    for (int i = 0; i < 4; ++i) e[i] = out[i], e[4 + i] = sat[i] ? 1.0 : 0.0;
    history.push_back(e);
    while (history.size() > cap) history.pop_front();
  }
};

struct Core {
  // Pinocchio
  pin::Model model;
  pin::Data data;
  ConstraintModels cmodels;
  ConstraintDatas cdatas;
  pin::ProximalSettings prox;
  struct ConstraintSpec {
    long j1, j2;
    pin::SE3 p1, p2;
    double kp, kd;
  };
  std::vector<ConstraintSpec> specs;
  // kinematics.ClosureConstants and the geometry
  double l1 = 0, l2sq = 0, h = 0;
  double karms[4][7] = {};  // bx, by, ux, uy, ox, oy, uh
  double tol = 1e-12;
  int max_iter = 30;
  // ClosedChainModel.set_params
  double visc[4] = {}, coul[4] = {}, vc = 1;
  double stops[4][4] = {};  // lo, hi, k, c
  double theta_stop[4] = {};
  double free_lo = 0, free_hi = 0;
  int substeps = 1;
  // the cache of the last closed configuration (ClosedChainModel._key, _pose, ...)
  bool has_key = false;
  double key[4] = {}, pose[4] = {}, inv[4][4] = {}, bq[4] = {}, arms[4][9] = {}, sc[2] = {};
  Eigen::VectorXd q = Eigen::VectorXd::Zero(NV);
  // scratch, and the work counter the bench reads
  Eigen::VectorXd v = Eigen::VectorXd::Zero(NV), tau = Eigen::VectorXd::Zero(NV);
  std::uint64_t dynamics_calls = 0;
  std::string error;  // what a VALUE / ARITH status means, for the exception
  Drive drive;  // SimBackend's drive chain on the compiled path

  void load_model(const std::string& text) {
    pin::Model m;
    m.loadFromString(text);
    if (m.nq != NV || m.nv != NV) throw std::runtime_error("the model must have 19 coordinates");
    model = m;
    data = pin::Data(model);
    cmodels.clear();
    cdatas.clear();
    for (const auto& s : specs) {
      pin::RigidConstraintModel cm(pin::CONTACT_3D, model, (pin::JointIndex)s.j1, s.p1,
                                   (pin::JointIndex)s.j2, s.p2, pin::LOCAL);
      cm.m_baumgarte_parameters.Kp = s.kp;
      cm.m_baumgarte_parameters.Kd = s.kd;
      cmodels.push_back(cm);
    }
    for (const auto& cm : cmodels) cdatas.push_back(pin::RigidConstraintData(cm));
    pin::initConstraintDynamics(model, data, cmodels, cdatas);
  }

  // kinematics.close_pose. OK: converged; FAIL: not; VALUE: math.sin/cos of an infinity.
  Status close_pose(const double qa[4], const double pose_in[4], Closure& out) const {
    for (int i = 0; i < 4; ++i) {
      const double qi = qa[i];
      if (std::isinf(qi)) return VALUE;
      const double* k = karms[i];
      const double bx = k[0], by = k[1], ux = k[2], uy = k[3], ox = k[4], oy = k[5], uh = k[6];
      const double c = std::cos(qi), s = std::sin(qi);
      double* e = out.elbows[i];
      e[0] = bx + l1 * c * ux - ox;
      e[1] = by + l1 * c * uy - oy;
      e[2] = -l1 * s;
      e[3] = s;
      e[4] = c;
      e[5] = ux;
      e[6] = uy;
      e[7] = uh;
    }
    double x = pose_in[0], y = pose_in[1], z = pose_in[2], th = pose_in[3];
    double st = NAN, ct = NAN;
    for (int it = 1; it <= max_iter; ++it) {
      if (std::isinf(th)) return VALUE;
      st = std::sin(th);
      ct = std::cos(th);
      double phi[4];
      double worst = 0.0;
      for (int i = 0; i < 4; ++i) {
        const double* e = out.elbows[i];
        const double uh = e[7];
        const double wx = e[0] - x + uh * st, wy = e[1] - y - uh * ct, wz = e[2] - z;
        const double f = wx * wx + wy * wy + wz * wz - l2sq;
        worst += std::fabs(f);
        out.w[i][0] = wx;
        out.w[i][1] = wy;
        out.w[i][2] = wz;
        phi[i] = f;
        out.rows[i][0] = -2.0 * wx;
        out.rows[i][1] = -2.0 * wy;
        out.rows[i][2] = -2.0 * wz;
        out.rows[i][3] = 2.0 * uh * (wx * ct + wy * st);
      }
      out.pose[0] = x, out.pose[1] = y, out.pose[2] = z, out.pose[3] = th;
      out.st = st, out.ct = ct;
      if (worst < tol) return OK;
      double step[4];
      if (!solve4(out.rows, phi, step)) return FAIL;
      x = x - step[0], y = y - step[1], z = z - step[2], th = th - step[3];
    }
    return FAIL;
  }

  // ClosedChainModel.close_from. OK fills the cache; FAIL = False; VALUE / ARITH = it raised.
  Status close_from(const double qa[4], const double pose_in[4]) {
    Closure sol;
    const Status s0 = close_pose(qa, pose_in, sol);
    if (s0 != OK) return s0;
    double inv_new[4][4];
    if (!inv4(sol.rows, inv_new)) return FAIL;
    double full[NV], arms_new[4][9], bq_new[4];
    for (int i = 0; i < 4; ++i) {
      const double qi = qa[i];
      const double wx = sol.w[i][0], wy = sol.w[i][1], wz = sol.w[i][2];
      const double* e = sol.elbows[i];
      const double s = e[3], c = e[4], ux = e[5], uy = e[6], uh = e[7];
      const double length = std::sqrt(wx * wx + wy * wy + wz * wz);
      if (length == 0.0) {
        error = "float division by zero";
        return ARITH;
      }
      const double vx = -(wx * ux + wy * uy) / length, vy = -(wy * ux - wx * uy) / length,
                   vz = -wz / length;
      const double ya = std::remainder(std::atan2(-vx, -vz) - qi, TWO_PI);
      full[3 * i] = qi;
      full[3 * i + 1] = ya;
      full[3 * i + 2] = std::asin(pymax(-1.0, pymin(1.0, vy)));
      bq_new[i] = -2.0 * l1 * (s * (wx * ux + wy * uy) + c * wz);
      double* a = arms_new[i];
      a[0] = s, a[1] = c, a[2] = vx, a[3] = vy, a[4] = vz, a[5] = length, a[6] = ux, a[7] = uy,
      a[8] = uh;
    }
    const double x = sol.pose[0], y = sol.pose[1], z = sol.pose[2];
    const double th = std::remainder(sol.pose[3], TWO_PI);  // finite: it converged
    const double st = sol.st, ct = sol.ct;
    full[12] = x, full[13] = y, full[14] = z, full[15] = th;
    full[16] = x - h * st, full[17] = y + h * ct, full[18] = z;
    for (int k = 0; k < NV; ++k) q[k] = full[k];
    pose[0] = x, pose[1] = y, pose[2] = z, pose[3] = th;
    for (int i = 0; i < 4; ++i) {
      bq[i] = bq_new[i];
      key[i] = qa[i];
      for (int k = 0; k < 9; ++k) arms[i][k] = arms_new[i][k];
      for (int k = 0; k < 4; ++k) inv[i][k] = inv_new[i][k];
    }
    sc[0] = st, sc[1] = ct;
    has_key = true;
    return OK;
  }

  Status fk_failed(const double qa[4]) {
    error = "forward kinematics failed at q = [" + fmt4(qa) + "]";
    return VALUE;
  }

  static std::string fmt4(const double* v) {
    std::string s;
    char buf[40];
    for (int i = 0; i < 4; ++i) {
      std::snprintf(buf, sizeof buf, "%s%.17g", i ? ", " : "", v[i]);
      s += buf;
    }
    return s;
  }

  // ClosedChainModel.close_at: OK, VALUE (its ValueError) or ARITH.
  Status close_at(const double k_in[4]) {
    double knew[4] = {k_in[0], k_in[1], k_in[2], k_in[3]};
    if (has_key && knew[0] == key[0] && knew[1] == key[1] && knew[2] == key[2] && knew[3] == key[3])
      return OK;
    double p[4] = {pose[0], pose[1], pose[2], pose[3]};
    if (has_key) {  // second-order predictor: pose + J dq
      double b[4];
      for (int i = 0; i < 4; ++i) b[i] = bq[i] * (knew[i] - key[i]);
      for (int j = 0; j < 4; ++j)
        p[j] = p[j] - inv[j][0] * b[0] - inv[j][1] * b[1] - inv[j][2] * b[2] - inv[j][3] * b[3];
    }
    const Status s = close_from(knew, p);
    if (s == OK) return OK;
    if (s != FAIL) {
      if (s == VALUE) error = "math domain error";
      return s;
    }
    // kinematics.solve_fk(key, guess=pose): close_pose from the last pose, then close_from there
    for (int i = 0; i < 4; ++i)
      if (!std::isfinite(knew[i])) return fk_failed(knew);
    Closure c;
    const double guess[4] = {pose[0], pose[1], pose[2], pose[3]};
    const Status t = close_pose(knew, guess, c);
    if (t == VALUE) {
      error = "math domain error";
      return VALUE;
    }
    if (t != OK) return fk_failed(knew);
    const double l2 = std::sqrt(l2sq);
    double residual = 0.0;  // Python's max(...) of non-negative values: the largest
    for (int i = 0; i < 4; ++i) {
      const double wx = c.w[i][0], wy = c.w[i][1], wz = c.w[i][2];
      const double r = std::fabs(std::sqrt(wx * wx + wy * wy + wz * wz) - l2);
      if (i == 0 || r > residual) residual = r;
    }
    if (!(residual < 1e-9)) return fk_failed(knew);
    const Status u = close_from(knew, c.pose);
    if (u == OK) return OK;
    if (u == FAIL) return fk_failed(knew);
    if (u == VALUE) error = "math domain error";
    return u;
  }

  // ClosedChainModel._velocity into v. OK or ARITH.
  Status velocity(const double qd[4]) {
    double b[4];
    for (int i = 0; i < 4; ++i) b[i] = -bq[i] * qd[i];
    double pd[4];
    for (int j = 0; j < 4; ++j)
      pd[j] = inv[j][0] * b[0] + inv[j][1] * b[1] + inv[j][2] * b[2] + inv[j][3] * b[3];
    const double xd = pd[0], yd = pd[1], zd = pd[2], thd = pd[3];
    const double st = sc[0], ct = sc[1];
    for (int i = 0; i < 4; ++i) {
      const double w = qd[i];
      const double* a = arms[i];
      const double s = a[0], c = a[1], vx = a[2], vz = a[4], length = a[5], ux = a[6], uy = a[7],
                   uh = a[8];
      if (length == 0.0) {
        error = "float division by zero";
        return ARITH;
      }
      const double rx = (xd - uh * ct * thd + l1 * s * ux * w) / length;
      const double ry = (yd - uh * st * thd + l1 * s * uy * w) / length;
      const double rz = (zd + l1 * c * w) / length;
      const double vxd = rx * ux + ry * uy, vyd = ry * ux - rx * uy;
      const double hor = vx * vx + vz * vz;
      if (hor == 0.0) {
        error = "float division by zero";
        return ARITH;
      }
      v[3 * i] = w;
      v[3 * i + 1] = (vz * vxd - vx * rz) / hor - w;
      v[3 * i + 2] = vyd / std::sqrt(hor);
    }
    v[12] = xd, v[13] = yd, v[14] = zd, v[15] = thd;
    v[16] = xd - h * ct * thd, v[17] = yd - h * st * thd, v[18] = zd;
    return OK;
  }

  // ClosedChainModel.accelerations at the cached configuration. OK or ARITH.
  Status accelerations(const double qd[4], const double tau_joint[4], const double* wrench,
                       double out[4]) {
    for (int k = 0; k < NV; ++k) tau[k] = 0.0;
    for (int i = 0; i < 4; ++i) {
      const double w = qd[i];
      const double fr = visc[i] * w + coul[i] * std::tanh(w / vc);
      tau[3 * i] = tau_joint[i] - fr;
    }
    if (wrench)
      for (int k = 0; k < 4; ++k) tau[12 + k] = wrench[k];
    const Status s = velocity(qd);
    if (s != OK) return s;
    if (pymin4(key) < free_lo || pymax4(key) > free_hi) {
      for (int i = 0; i < 4; ++i) {
        const double x = key[i], lo = stops[i][0], hi = stops[i][1];
        if (x > hi || x < lo) tau[3 * i] += contact(x, qd[i], lo, hi, stops[i][2], stops[i][3]);
      }
    }
    const double th = pose[3];
    if (th > theta_stop[1] || th < theta_stop[0])
      tau[15] += contact(th, v[15], theta_stop[0], theta_stop[1], theta_stop[2], theta_stop[3]);
    const auto& ddq = pin::constraintDynamics(model, data, q, v, tau, cmodels, cdatas, prox);
    ++dynamics_calls;
    for (int i = 0; i < 4; ++i) out[i] = ddq[3 * i];
    return OK;
  }

  bool penetrating() const {
    const double th = pose[3];
    if (th > theta_stop[1] || th < theta_stop[0]) return true;
    if (free_lo <= pymin4(key) && pymax4(key) <= free_hi) return false;
    for (int i = 0; i < 4; ++i)
      if (key[i] > stops[i][1] || key[i] < stops[i][0]) return true;
    return false;
  }

  // Integrator.advance from the cache (closed at q). On failure q_out holds the q it stopped near.
  Status advance(const double q0[4], const double qd0[4], const double tau_j[4], const double* w,
                 long n_steps, double hstep, double q_out[4], double qd_out[4], double qprev_out[4]) {
    double q[4], qd[4], acc[4], acc_new[4], q_prev[4], tmp[4];
    for (int i = 0; i < 4; ++i) q[i] = q0[i], qd[i] = qd0[i];
    auto fail = [&](Status s) {
      for (int i = 0; i < 4; ++i) q_out[i] = q[i];
      return s;
    };
    Status s = close_at(q);
    if (s != OK) return fail(s);
    if ((s = accelerations(qd, tau_j, w, acc)) != OK) return fail(s);
    const double hh = 0.5 * hstep * hstep;
    for (int i = 0; i < 4; ++i) q_prev[i] = q[i];
    bool in_contact = penetrating();
    const int fine = substeps;
    const double hf = hstep / fine;
    const double hhf = 0.5 * hf * hf;
    for (long step = 0; step < n_steps; ++step) {
      for (int i = 0; i < 4; ++i) q_prev[i] = q[i];
      if (!in_contact) {
        const double start[4] = {pose[0], pose[1], pose[2], pose[3]};
        double q_new[4];
        for (int i = 0; i < 4; ++i) q_new[i] = q[i] + hstep * qd[i] + hh * acc[i];
        bool free;
        const Status c = close_at(q_new);
        if (c == ARITH) return fail(c);
        free = c == OK && !penetrating();
        if (free) {  // the ordinary step, the same arithmetic as without stops
          for (int i = 0; i < 4; ++i) tmp[i] = qd[i] + hstep * acc[i];
          if ((s = accelerations(tmp, tau_j, w, acc_new)) != OK) return fail(s);
          for (int i = 0; i < 4; ++i) {
            qd[i] = qd[i] + 0.5 * hstep * (acc[i] + acc_new[i]);
            q[i] = q_new[i];
            acc[i] = acc_new[i];
          }
          continue;
        }
        const Status r = close_from(q, start);
        if (r == FAIL) {
          error = "cannot re-close at q = [" + fmt4(q) + "]";
          return fail(VALUE);
        }
        if (r != OK) {
          if (r == VALUE) error = "math domain error";
          return fail(r);
        }
      }
      for (int f = 0; f < fine; ++f) {
        for (int i = 0; i < 4; ++i) q[i] = q[i] + hf * qd[i] + hhf * acc[i];
        if ((s = close_at(q)) != OK) return fail(s);
        for (int i = 0; i < 4; ++i) tmp[i] = qd[i] + hf * acc[i];
        if ((s = accelerations(tmp, tau_j, w, acc_new)) != OK) return fail(s);
        for (int i = 0; i < 4; ++i) {
          qd[i] = qd[i] + 0.5 * hf * (acc[i] + acc_new[i]);
          acc[i] = acc_new[i];
        }
      }
      in_contact = penetrating();
    }
    for (int i = 0; i < 4; ++i) {
      if (!std::isfinite(qd[i])) {
        error = "non-finite velocity";
        return fail(VALUE);
      }
    }
    for (int i = 0; i < 4; ++i) q_out[i] = q[i], qd_out[i] = qd[i], qprev_out[i] = q_prev[i];
    return OK;
  }
};

// ------------------------------------------------------------------------- Python conversions

bool read_doubles(PyObject* seq, double* out, Py_ssize_t n, const char* what) {
  PyObject* fast = PySequence_Fast(seq, what);
  if (!fast) return false;
  if (PySequence_Fast_GET_SIZE(fast) != n) {
    PyErr_Format(PyExc_ValueError, "%s: expected %zd values", what, n);
    Py_DECREF(fast);
    return false;
  }
  PyObject** items = PySequence_Fast_ITEMS(fast);
  for (Py_ssize_t i = 0; i < n; ++i) {
    out[i] = PyFloat_AsDouble(items[i]);
    if (out[i] == -1.0 && PyErr_Occurred()) {
      Py_DECREF(fast);
      return false;
    }
  }
  Py_DECREF(fast);
  return true;
}

// Four doubles from a C-contiguous float64 buffer (a numpy array) or any sequence of floats.
bool read4(PyObject* obj, double out[4], const char* what) {
  if (PyObject_CheckBuffer(obj)) {
    Py_buffer view;
    if (PyObject_GetBuffer(obj, &view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) == 0) {
      const bool ok = view.itemsize == 8 && view.format && std::string(view.format) == "d" &&
                      view.len == 4 * 8;
      if (ok) std::memcpy(out, view.buf, 4 * sizeof(double));
      PyBuffer_Release(&view);
      if (ok) return true;
    } else {
      PyErr_Clear();
    }
  }
  return read_doubles(obj, out, 4, what);
}

// A sequence of `rows` sequences of `cols` doubles.
bool read_matrix(PyObject* seq, double* out, Py_ssize_t rows, Py_ssize_t cols, const char* what) {
  PyObject* fast = PySequence_Fast(seq, what);
  if (!fast) return false;
  bool ok = PySequence_Fast_GET_SIZE(fast) == rows;
  if (!ok) PyErr_Format(PyExc_ValueError, "%s: expected %zd rows", what, rows);
  for (Py_ssize_t r = 0; ok && r < rows; ++r)
    ok = read_doubles(PySequence_Fast_GET_ITEM(fast, r), out + r * cols, cols, what);
  Py_DECREF(fast);
  return ok;
}

PyObject* list_of(const double* v, Py_ssize_t n) {
  PyObject* out = PyList_New(n);
  if (!out) return nullptr;
  for (Py_ssize_t i = 0; i < n; ++i) {
    PyObject* x = PyFloat_FromDouble(v[i]);
    if (!x) {
      Py_DECREF(out);
      return nullptr;
    }
    PyList_SET_ITEM(out, i, x);
  }
  return out;
}

PyObject* tuple_of(const double* v, Py_ssize_t n) {
  PyObject* out = PyTuple_New(n);
  if (!out) return nullptr;
  for (Py_ssize_t i = 0; i < n; ++i) {
    PyObject* x = PyFloat_FromDouble(v[i]);
    if (!x) {
      Py_DECREF(out);
      return nullptr;
    }
    PyTuple_SET_ITEM(out, i, x);
  }
  return out;
}

struct PyCore {
  PyObject_HEAD Core* core;
};

// The cache as ClosedChainModel keeps it: (key, pose, inv rows, bq, arms tuples, sc, q_full).
PyObject* cache_tuple(const Core& c) {
  PyObject* inv = PyList_New(4);
  PyObject* arms = PyList_New(4);
  if (!inv || !arms) {
    Py_XDECREF(inv);
    Py_XDECREF(arms);
    return nullptr;
  }
  for (int i = 0; i < 4; ++i) {
    PyList_SET_ITEM(inv, i, list_of(c.inv[i], 4));
    PyList_SET_ITEM(arms, i, tuple_of(c.arms[i], 9));
  }
  return Py_BuildValue("(NNNNNNN)", list_of(c.key, 4), list_of(c.pose, 4), inv, list_of(c.bq, 4),
                       arms, tuple_of(c.sc, 2), list_of(c.q.data(), NV));
}

PyObject* raise_status(const Core& c, Status s, const double* q_at) {
  PyObject* type = s == ARITH ? PyExc_ZeroDivisionError : PyExc_ValueError;
  PyObject* args = Py_BuildValue("(sN)", c.error.c_str(), q_at ? list_of(q_at, 4) : list_of(c.key, 4));
  if (args) {
    PyErr_SetObject(type, args);
    Py_DECREF(args);
  }
  return nullptr;
}

int Core_init(PyCore* self, PyObject* args, PyObject*) {
  const char* text;
  Py_ssize_t len;
  PyObject *constraints, *consts, *prox;
  if (!PyArg_ParseTuple(args, "s#OOO", &text, &len, &constraints, &consts, &prox)) return -1;
  delete self->core;
  self->core = nullptr;
  auto* c = new Core();
  try {
    // constraints: [(j1, p1 (R row-major 9 + t 3), j2, p2, Kp, Kd), ...]
    PyObject* fast = PySequence_Fast(constraints, "constraints");
    if (!fast) throw std::runtime_error("");
    for (Py_ssize_t i = 0; i < PySequence_Fast_GET_SIZE(fast); ++i) {
      PyObject *p1, *p2;
      Core::ConstraintSpec spec;
      if (!PyArg_ParseTuple(PySequence_Fast_GET_ITEM(fast, i), "lOlOdd", &spec.j1, &p1, &spec.j2, &p2,
                            &spec.kp, &spec.kd)) {
        Py_DECREF(fast);
        throw std::runtime_error("");
      }
      double a[12], b[12];
      if (!read_doubles(p1, a, 12, "placement") || !read_doubles(p2, b, 12, "placement")) {
        Py_DECREF(fast);
        throw std::runtime_error("");
      }
      Eigen::Matrix3d ra, rb;
      for (int r = 0; r < 3; ++r)
        for (int k = 0; k < 3; ++k) ra(r, k) = a[3 * r + k], rb(r, k) = b[3 * r + k];
      spec.p1 = pin::SE3(ra, Eigen::Vector3d(a[9], a[10], a[11]));
      spec.p2 = pin::SE3(rb, Eigen::Vector3d(b[9], b[10], b[11]));
      c->specs.push_back(spec);
    }
    Py_DECREF(fast);
    // consts: (l1, l2sq, h, arms 4 x 7, tol, max_iter)
    PyObject* karms;
    if (!PyArg_ParseTuple(consts, "dddOdi", &c->l1, &c->l2sq, &c->h, &karms, &c->tol, &c->max_iter))
      throw std::runtime_error("");
    if (!read_matrix(karms, &c->karms[0][0], 4, 7, "closure arms")) throw std::runtime_error("");
    double accuracy, mu;
    int iters;
    if (!PyArg_ParseTuple(prox, "ddi", &accuracy, &mu, &iters)) throw std::runtime_error("");
    c->prox = pin::ProximalSettings(accuracy, mu, iters);
    c->load_model(std::string(text, (size_t)len));
  } catch (const std::exception& e) {
    delete c;
    if (!PyErr_Occurred()) PyErr_SetString(PyExc_RuntimeError, e.what());
    return -1;
  }
  self->core = c;
  return 0;
}

void Core_dealloc(PyCore* self) {
  delete self->core;
  Py_TYPE(self)->tp_free((PyObject*)self);
}

PyObject* Core_set_model(PyCore* self, PyObject* args) {
  const char* text;
  Py_ssize_t len;
  if (!PyArg_ParseTuple(args, "s#", &text, &len)) return nullptr;
  try {
    self->core->load_model(std::string(text, (size_t)len));
  } catch (const std::exception& e) {
    PyErr_SetString(PyExc_RuntimeError, e.what());
    return nullptr;
  }
  Py_RETURN_NONE;
}

// set_params(visc, coul, vc, stops (4 x (lo, hi, k, c)), theta_stop, free_lo, free_hi, substeps)
PyObject* Core_set_params(PyCore* self, PyObject* args) {
  PyObject *visc_o, *coul_o, *stops_o, *theta_o;
  double visc[4], coul[4], stops[16], theta[4], vc, free_lo, free_hi;
  int substeps;
  if (!PyArg_ParseTuple(args, "OOdOOddi", &visc_o, &coul_o, &vc, &stops_o, &theta_o, &free_lo,
                        &free_hi, &substeps))
    return nullptr;
  if (!read_doubles(visc_o, visc, 4, "viscous") || !read_doubles(coul_o, coul, 4, "coulomb") ||
      !read_matrix(stops_o, stops, 4, 4, "stops") || !read_doubles(theta_o, theta, 4, "theta stop"))
    return nullptr;
  if (substeps < 1) {
    PyErr_SetString(PyExc_ValueError, "substeps must be >= 1");
    return nullptr;
  }
  Core& c = *self->core;
  for (int i = 0; i < 4; ++i) {
    c.visc[i] = visc[i], c.coul[i] = coul[i], c.theta_stop[i] = theta[i];
    for (int k = 0; k < 4; ++k) c.stops[i][k] = stops[4 * i + k];
  }
  c.vc = vc, c.free_lo = free_lo, c.free_hi = free_hi, c.substeps = substeps;
  Py_RETURN_NONE;
}

// load(key, pose, inv, bq, arms, sc, q_full): ClosedChainModel's cache into the core.
PyObject* Core_load(PyCore* self, PyObject* args) {
  PyObject *key, *pose, *inv, *bq, *arms, *sc, *qf;
  if (!PyArg_ParseTuple(args, "OOOOOOO", &key, &pose, &inv, &bq, &arms, &sc, &qf)) return nullptr;
  Core& c = *self->core;
  double k[4], p[4], iv[16], b[4], a[36], s[2], qq[NV];
  if (!read_doubles(key, k, 4, "key") || !read_doubles(pose, p, 4, "pose") ||
      !read_matrix(inv, iv, 4, 4, "inv") || !read_doubles(bq, b, 4, "bq") ||
      !read_matrix(arms, a, 4, 9, "arms") || !read_doubles(sc, s, 2, "sc") ||
      !read_doubles(qf, qq, NV, "q_full"))
    return nullptr;
  for (int i = 0; i < 4; ++i) {
    c.key[i] = k[i], c.pose[i] = p[i], c.bq[i] = b[i];
    for (int j = 0; j < 4; ++j) c.inv[i][j] = iv[4 * i + j];
    for (int j = 0; j < 9; ++j) c.arms[i][j] = a[9 * i + j];
  }
  c.sc[0] = s[0], c.sc[1] = s[1];
  for (int j = 0; j < NV; ++j) c.q[j] = qq[j];
  c.has_key = true;
  Py_RETURN_NONE;
}

PyObject* Core_state(PyCore* self, PyObject*) {
  if (!self->core->has_key) Py_RETURN_NONE;
  return cache_tuple(*self->core);
}

PyObject* Core_close_at(PyCore* self, PyObject* arg) {
  double k[4];
  if (!read_doubles(arg, k, 4, "q_a")) return nullptr;
  const Status s = self->core->close_at(k);
  if (s != OK) return raise_status(*self->core, s, k);
  Py_RETURN_NONE;
}

PyObject* Core_penetrating(PyCore* self, PyObject*) {
  return PyBool_FromLong(self->core->penetrating());
}

bool read_wrench(PyObject* obj, double w[4], const double** wp) {
  *wp = nullptr;
  if (obj == Py_None) return true;
  if (!read4(obj, w, "wrench")) return false;
  *wp = w;
  return true;
}

// accelerations(qd, tau, wrench | None) -> qdd_a (list) at the cached configuration
PyObject* Core_accelerations(PyCore* self, PyObject* args) {
  PyObject *qd_o, *tau_o, *w_o;
  if (!PyArg_ParseTuple(args, "OOO", &qd_o, &tau_o, &w_o)) return nullptr;
  double qd[4], tau[4], w[4], out[4];
  const double* wp;
  if (!read_doubles(qd_o, qd, 4, "qd") || !read_doubles(tau_o, tau, 4, "tau") || !read_wrench(w_o, w, &wp))
    return nullptr;
  Status s;
  try {
    s = self->core->accelerations(qd, tau, wp, out);
  } catch (const std::exception& e) {
    PyErr_SetString(PyExc_RuntimeError, e.what());
    return nullptr;
  }
  if (s != OK) return raise_status(*self->core, s, nullptr);
  return list_of(out, 4);
}

// advance(q, qd, tau, wrench | None, n_steps, h) -> (q, qd, q_prev, cache tuple); raises
// ValueError / ZeroDivisionError (message, q it stopped near) as the Python Integrator would.
PyObject* Core_advance(PyCore* self, PyObject* args) {
  PyObject *q_o, *qd_o, *tau_o, *w_o;
  long n;
  double hstep;
  if (!PyArg_ParseTuple(args, "OOOOld", &q_o, &qd_o, &tau_o, &w_o, &n, &hstep)) return nullptr;
  double q[4], qd[4], tau[4], w[4], q_out[4], qd_out[4], qprev[4];
  const double* wp;
  if (!read_doubles(q_o, q, 4, "q") || !read_doubles(qd_o, qd, 4, "qd") ||
      !read4(tau_o, tau, "tau") || !read_wrench(w_o, w, &wp))
    return nullptr;
  Core& c = *self->core;
  if (!c.has_key) {
    PyErr_SetString(PyExc_RuntimeError, "load() the model's configuration first");
    return nullptr;
  }
  Status s;
  try {
    s = c.advance(q, qd, tau, wp, n, hstep, q_out, qd_out, qprev);
  } catch (const std::exception& e) {
    PyErr_SetString(PyExc_RuntimeError, e.what());
    return nullptr;
  }
  if (s != OK) return raise_status(c, s, q_out);
  return Py_BuildValue("(NNNN)", list_of(q_out, 4), list_of(qd_out, 4), list_of(qprev, 4), cache_tuple(c));
}

// dynamics_only(n): n calls of constraintDynamics at the cached configuration with the last
// velocity and torque, nothing else: the bench's cost floor.
PyObject* Core_dynamics_only(PyCore* self, PyObject* arg) {
  const long n = PyLong_AsLong(arg);
  if (n == -1 && PyErr_Occurred()) return nullptr;
  Core& c = *self->core;
  for (long i = 0; i < n; ++i) pin::constraintDynamics(c.model, c.data, c.q, c.v, c.tau, c.cmodels, c.cdatas, c.prox);
  Py_RETURN_NONE;
}

PyObject* Core_get_calls(PyCore* self, void*) {
  return PyLong_FromUnsignedLongLong(self->core->dynamics_calls);
}

// ---- SimBackend's drive chain on the compiled path: its state lives here (par4_sim.drives) ----

// A torque command's four doubles, refused unless finite (validate_command's job; never a code
// from a NaN).
bool read_command(PyObject* obj, double t[4]) {
  if (!read4(obj, t, "tau")) return false;
  for (int i = 0; i < 4; ++i) {
    if (!std::isfinite(t[i])) {
      PyErr_SetString(PyExc_ValueError, "torque command is not finite");
      return false;
    }
  }
  return true;
}

PyObject* f64_array(const double* v) {
  npy_intp n = 4;
  PyObject* a = PyArray_SimpleNew(1, &n, NPY_FLOAT64);
  if (a) std::memcpy(PyArray_DATA(reinterpret_cast<PyArrayObject*>(a)), v, 4 * sizeof(double));
  return a;
}

PyObject* bool_array(const bool* v) {
  npy_intp n = 4;
  PyObject* a = PyArray_SimpleNew(1, &n, NPY_BOOL);
  if (a) {
    auto* d = static_cast<npy_bool*>(PyArray_DATA(reinterpret_cast<PyArrayObject*>(a)));
    for (int i = 0; i < 4; ++i) d[i] = v[i] ? 1 : 0;
  }
  return a;
}

bool read_bools4(PyObject* obj, bool out[4], const char* what) {
  PyObject* fast = PySequence_Fast(obj, what);
  if (!fast) return false;
  if (PySequence_Fast_GET_SIZE(fast) != 4) {
    PyErr_Format(PyExc_ValueError, "%s: expected 4 values", what);
    Py_DECREF(fast);
    return false;
  }
  for (int i = 0; i < 4; ++i) {
    const int t = PyObject_IsTrue(PySequence_Fast_GET_ITEM(fast, i));
    if (t < 0) {
      Py_DECREF(fast);
      return false;
    }
    out[i] = t != 0;
  }
  Py_DECREF(fast);
  return true;
}

bitgen_t* bitgen_of(PyObject* cap) { return static_cast<bitgen_t*>(PyCapsule_GetPointer(cap, "BitGenerator")); }

// drive_setup(timeout_periods, internal_steps, h, encoder_step, half, fs, step, tpv, lo, hi, history_len)
PyObject* Core_drive_setup(PyCore* self, PyObject* args) {
  Drive& d = self->core->drive;
  long cap;
  if (!PyArg_ParseTuple(args, "lldd" "Ldddddl", &d.timeout, &d.n_steps, &d.h, &d.enc, &d.dac.half, &d.dac.fs,
                        &d.dac.step, &d.dac.tpv, &d.dac.lo, &d.dac.hi, &cap))
    return nullptr;
  if (cap < 1 || d.n_steps < 1) {
    PyErr_SetString(PyExc_ValueError, "history length and internal steps must be >= 1");
    return nullptr;
  }
  d.cap = (size_t)cap;
  d.ready = true;
  Py_RETURN_NONE;
}

// drive_faults(delay, alpha | None, wrench | None, noise_std, dropout): SimBackend._fault_terms
PyObject* Core_drive_faults(PyCore* self, PyObject* args) {
  Drive& d = self->core->drive;
  PyObject *alpha_o, *wrench_o;
  long delay;
  double noise, dropout, alpha[4], wrench[4];
  if (!PyArg_ParseTuple(args, "lOOdd", &delay, &alpha_o, &wrench_o, &noise, &dropout)) return nullptr;
  if ((alpha_o != Py_None && !read4(alpha_o, alpha, "alpha")) || (wrench_o != Py_None && !read4(wrench_o, wrench, "wrench")))
    return nullptr;
  d.delay = delay, d.noise = noise, d.dropout = dropout;
  d.has_alpha = alpha_o != Py_None, d.has_wrench = wrench_o != Py_None;
  for (int i = 0; i < 4; ++i) d.alpha[i] = d.has_alpha ? alpha[i] : 0.0, d.wrench[i] = d.has_wrench ? wrench[i] : 0.0;
  Py_RETURN_NONE;
}

// drive_reset(q_read): torque off, nothing latched or in flight, at rest reading q_read
PyObject* Core_drive_reset(PyCore* self, PyObject* arg) {
  Drive& d = self->core->drive;
  double q[4];
  if (!read4(arg, q, "q_read")) return nullptr;
  d.has_cmd = false, d.stale = 0;
  d.history.clear();
  for (int i = 0; i < 4; ++i) d.cmd[i] = 0.0, d.clipped[i] = false, d.effort[i] = 0.0, d.saturated[i] = false,
                              d.q_read[i] = q[i], d.qd_read[i] = 0.0;
  Py_RETURN_NONE;
}

// drive_apply(tau): SimBackend.apply on a command validate_command has checked
PyObject* Core_drive_apply(PyCore* self, PyObject* arg) {
  Drive& d = self->core->drive;
  double t[4];
  if (!read_command(arg, t)) return nullptr;
  condition4(d.dac, t, d.cmd, d.clipped);
  d.has_cmd = true, d.stale = 0;
  Py_RETURN_NONE;
}

// drive_latch(torques, clipped): SimBackend.apply_codes (the codes already turned into torques)
PyObject* Core_drive_latch(PyCore* self, PyObject* args) {
  Drive& d = self->core->drive;
  PyObject *t_o, *c_o;
  double t[4];
  bool c[4];
  if (!PyArg_ParseTuple(args, "OO", &t_o, &c_o) || !read4(t_o, t, "torques") || !read_bools4(c_o, c, "clipped"))
    return nullptr;
  for (int i = 0; i < 4; ++i) d.cmd[i] = t[i], d.clipped[i] = c[i];
  d.has_cmd = true, d.stale = 0;
  Py_RETURN_NONE;
}

PyObject* Core_drive_latched(PyCore* self, PyObject*) {
  const Drive& d = self->core->drive;
  if (!d.has_cmd) Py_RETURN_NONE;
  return Py_BuildValue("(NN)", f64_array(d.cmd), bool_array(d.clipped));
}

PyObject* Core_drive_torque_off(PyCore* self, PyObject*) {
  self->core->drive.has_cmd = false;
  self->core->drive.history.clear();
  Py_RETURN_NONE;
}

PyObject* Core_drive_clear_history(PyCore* self, PyObject*) {
  self->core->drive.history.clear();
  Py_RETURN_NONE;
}

PyObject* Core_drive_timed_out(PyCore* self, PyObject*) {
  const Drive& d = self->core->drive;
  return PyBool_FromLong(d.has_cmd && d.stale > d.timeout);
}

// drive_readings() -> (q, qd, effort, saturated) as new arrays: what the drives report now
PyObject* Core_drive_readings(PyCore* self, PyObject*) {
  const Drive& d = self->core->drive;
  return Py_BuildValue("(NNNN)", f64_array(d.q_read), f64_array(d.qd_read), f64_array(d.effort),
                       bool_array(d.saturated));
}

// drive_hold(effort, saturated, bitgen, q_true, q_before_last): a period of SimBackend.advance's
// handover branch (at rest, the servo holding the load): nothing in flight, the effort given.
PyObject* Core_drive_hold(PyCore* self, PyObject* args) {
  Drive& d = self->core->drive;
  PyObject *e_o, *s_o, *cap, *qt_o, *qp_o;
  double e[4], qt[4], qp[4], q[4], qd[4];
  bool sat[4];
  if (!PyArg_ParseTuple(args, "OOOOO", &e_o, &s_o, &cap, &qt_o, &qp_o) || !read4(e_o, e, "effort") ||
      !read_bools4(s_o, sat, "saturated") || !read4(qt_o, qt, "q_true") || !read4(qp_o, qp, "q_before_last"))
    return nullptr;
  bitgen_t* bg = bitgen_of(cap);
  if (!bg) return nullptr;
  d.stale += 1;
  d.history.clear();
  for (int i = 0; i < 4; ++i) d.effort[i] = e[i], d.saturated[i] = sat[i];
  sense4(bg, qt, qp, d.q_read, d.noise, d.dropout, d.enc, d.h, q, qd);
  for (int i = 0; i < 4; ++i) d.q_read[i] = q[i], d.qd_read[i] = qd[i];
  Py_RETURN_NONE;
}

// drive_period(q, qd, q_before_last, braked, bitgen) -> (q, qd, q_prev, cache) | None (braked: the
// integrator not advanced): SimBackend.advance's ordinary branch, line for line. On a simulation
// failure it raises as advance() does, with nothing of the drive changed.
PyObject* Core_drive_period(PyCore* self, PyObject* args) {
  Core& c = *self->core;
  Drive& d = c.drive;
  PyObject *q_o, *qd_o, *qp_o, *cap;
  int braked;
  double q[4], qd[4], qp[4];
  if (!PyArg_ParseTuple(args, "OOOpO", &q_o, &qd_o, &qp_o, &braked, &cap) || !read4(q_o, q, "q") ||
      !read4(qd_o, qd, "qd") || !read4(qp_o, qp, "q_before_last"))
    return nullptr;
  bitgen_t* bg = bitgen_of(cap);
  if (!bg) return nullptr;
  if (!d.ready) {
    PyErr_SetString(PyExc_RuntimeError, "drive_setup() first");
    return nullptr;
  }
  static const double zero[4] = {0.0, 0.0, 0.0, 0.0};
  static const bool unclipped[4] = {false, false, false, false};
  const long stale = d.stale + 1;
  // Servo off, timed out or braked: zero output at once, and nothing left in flight.
  const bool live = d.has_cmd && stale <= d.timeout && !braked;
  double cmd[4], out[4];
  bool cl[4], sat[4];
  for (int i = 0; i < 4; ++i) cmd[i] = live ? d.cmd[i] : zero[i], cl[i] = live ? d.clipped[i] : unclipped[i];
  if (d.delay == 0 || !live) {
    for (int i = 0; i < 4; ++i) out[i] = cmd[i], sat[i] = cl[i];
  } else if (d.history.size() >= (size_t)d.delay) {
    const auto& e = d.history[d.history.size() - (size_t)d.delay];
    for (int i = 0; i < 4; ++i) out[i] = e[i], sat[i] = e[4 + i] != 0.0;
  } else {
    for (int i = 0; i < 4; ++i) out[i] = zero[i], sat[i] = unclipped[i];
  }
  PyObject* result = Py_None;
  double q_true[4], q_prev[4];
  for (int i = 0; i < 4; ++i) q_true[i] = q[i], q_prev[i] = qp[i];
  if (!braked) {  // braked: the joints stay locked at rest, the integrator is not advanced
    double applied[4], q_out[4], qd_out[4], qprev_out[4];
    for (int i = 0; i < 4; ++i) applied[i] = live ? (d.has_alpha ? d.alpha[i] * out[i] : out[i]) : zero[i];
    if (!c.has_key) {
      PyErr_SetString(PyExc_RuntimeError, "load() the model's configuration first");
      return nullptr;
    }
    Status s;
    try {
      s = c.advance(q, qd, applied, d.has_wrench ? d.wrench : nullptr, d.n_steps, d.h, q_out, qd_out, qprev_out);
    } catch (const std::exception& e) {
      PyErr_SetString(PyExc_RuntimeError, e.what());
      return nullptr;
    }
    if (s != OK) return raise_status(c, s, q_out);  // nothing of the drive changed
    result = Py_BuildValue("(NNNN)", list_of(q_out, 4), list_of(qd_out, 4), list_of(qprev_out, 4), cache_tuple(c));
    if (!result) return nullptr;
    for (int i = 0; i < 4; ++i) q_true[i] = q_out[i], q_prev[i] = qprev_out[i];
  } else {
    Py_INCREF(result);
  }
  d.stale = stale;
  if (!live) d.history.clear();
  d.push(cmd, cl);
  for (int i = 0; i < 4; ++i) d.effort[i] = out[i], d.saturated[i] = sat[i];
  double rq[4], rqd[4];
  sense4(bg, q_true, q_prev, d.q_read, d.noise, d.dropout, d.enc, d.h, rq, rqd);
  for (int i = 0; i < 4; ++i) d.q_read[i] = rq[i], d.qd_read[i] = rqd[i];
  return result;
}

PyMethodDef Core_methods[] = {
    {"set_model", (PyCFunction)Core_set_model, METH_VARARGS, "reload the Model (saveToString text)"},
    {"set_params", (PyCFunction)Core_set_params, METH_VARARGS, "friction, stops, sub-steps"},
    {"load", (PyCFunction)Core_load, METH_VARARGS, "ClosedChainModel's cache into the core"},
    {"state", (PyCFunction)Core_state, METH_NOARGS, "the core's cache, as ClosedChainModel keeps it"},
    {"close_at", (PyCFunction)Core_close_at, METH_O, "ClosedChainModel.close_at"},
    {"penetrating", (PyCFunction)Core_penetrating, METH_NOARGS, "ClosedChainModel.penetrating"},
    {"accelerations", (PyCFunction)Core_accelerations, METH_VARARGS, "ClosedChainModel.accelerations"},
    {"advance", (PyCFunction)Core_advance, METH_VARARGS, "Integrator.advance"},
    {"dynamics_only", (PyCFunction)Core_dynamics_only, METH_O, "n bare constraintDynamics calls"},
    {"drive_setup", (PyCFunction)Core_drive_setup, METH_VARARGS, "SimBackend's drive settings"},
    {"drive_faults", (PyCFunction)Core_drive_faults, METH_VARARGS, "SimBackend._fault_terms"},
    {"drive_reset", (PyCFunction)Core_drive_reset, METH_O, "the drive at rest, reading q"},
    {"drive_apply", (PyCFunction)Core_drive_apply, METH_O, "SimBackend.apply"},
    {"drive_latch", (PyCFunction)Core_drive_latch, METH_VARARGS, "SimBackend.apply_codes"},
    {"drive_latched", (PyCFunction)Core_drive_latched, METH_NOARGS, "SimBackend.latched"},
    {"drive_torque_off", (PyCFunction)Core_drive_torque_off, METH_NOARGS, "SimBackend.torque_off"},
    {"drive_clear_history", (PyCFunction)Core_drive_clear_history, METH_NOARGS, "nothing in flight"},
    {"drive_timed_out", (PyCFunction)Core_drive_timed_out, METH_NOARGS, "SimBackend.timed_out"},
    {"drive_readings", (PyCFunction)Core_drive_readings, METH_NOARGS, "(q, qd, effort, saturated)"},
    {"drive_hold", (PyCFunction)Core_drive_hold, METH_VARARGS, "SimBackend.advance, handing over"},
    {"drive_period", (PyCFunction)Core_drive_period, METH_VARARGS, "SimBackend.advance"},
    {nullptr, nullptr, 0, nullptr}};

PyGetSetDef Core_getset[] = {
    {"dynamics_calls", (getter)Core_get_calls, nullptr, "constraintDynamics calls made by the core", nullptr},
    {nullptr, nullptr, nullptr, nullptr, nullptr}};

PyTypeObject CoreType = {PyVarObject_HEAD_INIT(nullptr, 0)};

// ---- the drive chain's per-period arithmetic (par4_sim.drives), for SimBackend's compiled path ----


// sense(bitgen capsule, q_true, q_before_last, q_old, std, dropout, step, h) -> (q, qd) as lists:
// SimBackend._sense's readings, drawing from the same numpy Generator (its BitGenerator's capsule,
// numpy's own random_standard_normal) in the same order: 4 standard normals, then 4 uniforms.
// Python's round() as pyround; the counts are integers below 2^53, so their difference is exact
// as doubles too.
PyObject* drive_sense(PyObject*, PyObject* args) {
  PyObject *cap, *qt_o, *qp_o, *qo_o;
  double std_, p, step, h;
  if (!PyArg_ParseTuple(args, "OOOOdddd", &cap, &qt_o, &qp_o, &qo_o, &std_, &p, &step, &h)) return nullptr;
  auto* bg = static_cast<bitgen_t*>(PyCapsule_GetPointer(cap, "BitGenerator"));
  if (!bg) return nullptr;
  double qt[4], qp[4], qo[4], q[4], qd[4];
  if (!read4(qt_o, qt, "q_true") || !read4(qp_o, qp, "q_before_last") || !read4(qo_o, qo, "q_old"))
    return nullptr;
  sense4(bg, qt, qp, qo, std_, p, step, h, q, qd);
  return Py_BuildValue("(NN)", list_of(q, 4), list_of(qd, 4));
}

// condition(tau, half, fs, step, tpv, lo, hi) -> (torque list, clipped list of bools): dac_codes and
// code_torque of par4_sim.drives in one call, on a command validate_command has checked.
PyObject* drive_condition(PyObject*, PyObject* args) {
  PyObject* tau_o;
  long long half;
  double fs, step, tpv, lo, hi;
  if (!PyArg_ParseTuple(args, "OLddddd", &tau_o, &half, &fs, &step, &tpv, &lo, &hi)) return nullptr;
  double t[4], out[4];
  bool cl[4];
  if (!read_command(tau_o, t)) return nullptr;
  condition4(Dac{half, fs, step, tpv, lo, hi}, t, out, cl);
  PyObject* clipped = PyList_New(4);
  if (!clipped) return nullptr;
  for (int i = 0; i < 4; ++i) {
    PyObject* b = cl[i] ? Py_True : Py_False;
    Py_INCREF(b);
    PyList_SET_ITEM(clipped, i, b);
  }
  return Py_BuildValue("(NN)", list_of(out, 4), clipped);
}

PyMethodDef module_methods[] = {
    {"sense", drive_sense, METH_VARARGS, "SimBackend._sense's readings"},
    {"condition", drive_condition, METH_VARARGS, "dac_codes + code_torque"},
    {nullptr, nullptr, 0, nullptr}};


PyModuleDef module_def = {PyModuleDef_HEAD_INIT, "_plant_core",
                          "par4_sim's compiled closed-chain integrator (see par4_sim.model)", -1,
                          module_methods};

}  // namespace

PyMODINIT_FUNC PyInit__plant_core() {
  import_array();  // numpy's C API: the drive's readings as arrays
  CoreType.tp_name = "par4_sim._plant_core.Core";
  CoreType.tp_basicsize = sizeof(PyCore);
  CoreType.tp_flags = Py_TPFLAGS_DEFAULT;
  CoreType.tp_doc = "Core(model_text, constraints, closure_constants, prox)";
  CoreType.tp_new = PyType_GenericNew;
  CoreType.tp_init = (initproc)Core_init;
  CoreType.tp_dealloc = (destructor)Core_dealloc;
  CoreType.tp_methods = Core_methods;
  CoreType.tp_getset = Core_getset;
  if (PyType_Ready(&CoreType) < 0) return nullptr;
  PyObject* m = PyModule_Create(&module_def);
  if (!m) return nullptr;
  Py_INCREF(&CoreType);
  if (PyModule_AddObject(m, "Core", (PyObject*)&CoreType) < 0) {
    Py_DECREF(&CoreType);
    Py_DECREF(m);
    return nullptr;
  }
  PyModule_AddStringConstant(m, "PINOCCHIO_VERSION", PINOCCHIO_VERSION);
  PyModule_AddIntConstant(m, "DRIVE_STATE", 1);  // Core holds SimBackend's drive state (drive_*)
  return m;
}
