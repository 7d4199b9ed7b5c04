// par4_control._control_core: the controller's tick (par4_control.controllers.Controller.update,
// JointReference.sample, the joint state's doubles, and the node's whole steady tick, Core.tick:
// ControllerNode.python_tick) in C.
//
// A line-by-line transcription of the Python reference: the same IEEE operations in the same order
// (no -ffast-math, no FMA contraction), numpy's elementwise rules (np.where, np.maximum/minimum,
// np.abs) and the 4 x 4 products as numpy computes them for the controller's matrices (every row of
// the synchronisation matrix T and of I + beta T has at most two non-zero entries, so any order of
// the sum gives the same bits; a zero sum is +0, as numpy's BLAS product gives it). Both paths give
// the same bytes (test/test_control_core.py). Change both or neither.
//
// Plain CPython C API and the buffer protocol: no numpy C API, no binding library.
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <string.h>

#define N 4
#define CAP 64  // history depth (delay_steps + 2) the core holds; deeper gains stay on the Python law

enum { PD = 0, SPD = 1, SPD_TDE = 2 };

typedef struct {
  int type;
  double kp[N], kd[N], kp_star[N], kd_star[N], m_bar[N], limit[N], neg_limit[N];
  double coupling[N][N];  // I + beta T (identity for PD): Gains.coupling()
  int delay;              // L, control periods
  int filtered;           // accel_filter_hz > 0
  double filter_a;        // 1 - exp(-2 pi f T), computed by the caller as Python does
  double st2;             // sample_time ** 2, computed by the caller as Python does
} Law;

// A deque(maxlen=...) of 4-vectors: the last `maxlen` appended, oldest first.
typedef struct {
  double v[CAP][N];
  int head;  // slot of the next append
  int n;     // current length
  int maxlen;
} Hist;

static void hist_append(Hist* h, const double* x) {
  memcpy(h->v[h->head], x, sizeof(double) * N);
  h->head = (h->head + 1) % CAP;
  if (h->n < h->maxlen) h->n += 1;
}
// h[-j] (j = 1: newest); 1 <= j <= n.
static const double* hist_back(const Hist* h, int j) { return h->v[(h->head - j + CAP) % CAP]; }
static void hist_clear(Hist* h) { h->n = 0; }

typedef struct {
  PyObject_HEAD
  Law cur, prev;
  int has_prev;
  int blend_ticks, blend_left;
  double tolerance;
  Hist q_hist, tau_hist;
  double qdd_filtered[N];
  double pending[N];
  int has_pending;
  int seeded;
} Core;

static const double T_SYNC[N][N] = {{1, -1, 0, 0}, {0, 1, -1, 0}, {0, 0, 1, -1}, {-1, 0, 0, 1}};

// numpy's A @ x for these matrices (see the header): the accumulator starts at +0.
static void matvec(const double a[N][N], const double* x, double* y) {
  for (int i = 0; i < N; ++i) {
    double acc = 0.0;
    for (int j = 0; j < N; ++j) acc += a[i][j] * x[j];
    y[i] = acc;
  }
}

// ---- arguments ------------------------------------------------------------------------------

// float64 as numpy exports it: "d", "<d", or "=d" for an unaligned array (a view into a message's
// bytes, cdr.RawPacker.values); the values are copied with memcpy, so alignment does not matter.
static int is_double_format(const char* f) {
  return strcmp(f, "d") == 0 || strcmp(f, "<d") == 0 || strcmp(f, "=d") == 0;
}

// Exactly `count` float64 from a C-contiguous buffer (bytes, bytearray, a numpy array).
static int read_doubles(PyObject* obj, double* out, Py_ssize_t count, const char* what) {
  Py_buffer view;
  if (PyObject_GetBuffer(obj, &view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) return -1;
  int ok = view.len == (Py_ssize_t)(sizeof(double) * count) && view.itemsize == sizeof(double) &&
           (view.format == NULL || is_double_format(view.format));
  if (ok) memcpy(out, view.buf, sizeof(double) * count);
  PyBuffer_Release(&view);
  if (!ok) PyErr_Format(PyExc_ValueError, "%s: expected %zd float64 values", what, count);
  return ok ? 0 : -1;
}

static int writable_doubles(PyObject* obj, Py_buffer* view, Py_ssize_t count, const char* what) {
  if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE | PyBUF_FORMAT) < 0) return -1;
  if (view->len != (Py_ssize_t)(sizeof(double) * count) || view->itemsize != sizeof(double) ||
      (view->format != NULL && !is_double_format(view->format))) {
    PyBuffer_Release(view);
    PyErr_Format(PyExc_ValueError, "%s: expected a writable buffer of %zd float64 values", what, count);
    return -1;
  }
  return 0;
}

// (type, kp, kd, kp_star, kd_star, m_bar, limit, coupling (16), delay, filtered, filter_a, st2)
static int parse_law(PyObject* spec, Law* law) {
  PyObject *kp, *kd, *kps, *kds, *mb, *lim, *cpl;
  Law l;
  if (!PyArg_ParseTuple(spec, "iOOOOOOOiidd;law: (type, kp, kd, kp_star, kd_star, m_bar, limit, coupling, "
                              "delay, filtered, filter_a, st2)",
                        &l.type, &kp, &kd, &kps, &kds, &mb, &lim, &cpl, &l.delay, &l.filtered, &l.filter_a,
                        &l.st2))
    return -1;
  if (l.type < PD || l.type > SPD_TDE) {
    PyErr_SetString(PyExc_ValueError, "law: type must be 0 (pd), 1 (spd) or 2 (spd_tde)");
    return -1;
  }
  if (l.delay < 1 || l.delay + 2 > CAP) {
    PyErr_Format(PyExc_ValueError, "law: delay must be in [1, %d]", CAP - 2);
    return -1;
  }
  if (read_doubles(kp, l.kp, N, "kp") || read_doubles(kd, l.kd, N, "kd") || read_doubles(kps, l.kp_star, N, "kp_star") ||
      read_doubles(kds, l.kd_star, N, "kd_star") || read_doubles(mb, l.m_bar, N, "m_bar") ||
      read_doubles(lim, l.limit, N, "limit") || read_doubles(cpl, &l.coupling[0][0], N * N, "coupling"))
    return -1;
  for (int i = 0; i < N; ++i) {
    l.neg_limit[i] = -l.limit[i];
    int nonzero = 0;
    for (int j = 0; j < N; ++j) nonzero += l.coupling[i][j] != 0.0;
    if (nonzero > 2) {
      PyErr_SetString(PyExc_ValueError, "law: coupling rows may have at most two non-zero entries");
      return -1;
    }
  }
  *law = l;
  return 0;
}

// ---- the law --------------------------------------------------------------------------------

typedef struct {  // controllers.Output's fields, in its order (the controller state's rows 3-9)
  double e[N], e_s[N], E[N], E_dot[N], n_hat[N], u[N], tau[N];
} Out;

// Controller._measured_accel
static void measured_accel(Core* c, const Law* g, double* out) {
  int lag = g->delay;
  if (c->q_hist.n < lag + 2) {
    for (int i = 0; i < N; ++i) out[i] = 0.0;
    return;
  }
  // q_{k-L+1}, q_{k-L}, q_{k-L-1}: deque indices newest - lag + 1 ... = h[-lag], h[-lag-1], h[-lag-2]
  const double* qa = hist_back(&c->q_hist, lag);
  const double* qb = hist_back(&c->q_hist, lag + 1);
  const double* qc = hist_back(&c->q_hist, lag + 2);
  double raw[N];
  for (int i = 0; i < N; ++i) raw[i] = (qa[i] - 2.0 * qb[i] + qc[i]) / g->st2;
  if (!g->filtered) {
    memcpy(out, raw, sizeof raw);
    return;
  }
  for (int i = 0; i < N; ++i) c->qdd_filtered[i] = c->qdd_filtered[i] + g->filter_a * (raw[i] - c->qdd_filtered[i]);
  memcpy(out, c->qdd_filtered, sizeof raw);
}

// Controller._law
static void law(Core* c, const Law* g, const double* q_d, const double* qd_d, const double* qdd_d, const double* q,
                const double* qd, Out* o) {
  double e_dot[N];
  for (int i = 0; i < N; ++i) {
    o->e[i] = q_d[i] - q[i];
    e_dot[i] = qd_d[i] - qd[i];
  }
  matvec(T_SYNC, o->e, o->e_s);
  matvec(g->coupling, o->e, o->E);
  matvec(g->coupling, e_dot, o->E_dot);
  if (g->type != SPD_TDE) {
    for (int i = 0; i < N; ++i) {
      o->tau[i] = g->kp[i] * o->E[i] + g->kd[i] * o->E_dot[i];
      o->n_hat[i] = o->u[i] = 0.0;
    }
    return;
  }
  for (int i = 0; i < N; ++i) o->u[i] = qdd_d[i] + g->kd_star[i] * o->E_dot[i] + g->kp_star[i] * o->E[i];
  int lag = g->delay;
  static const double zero[N] = {0.0, 0.0, 0.0, 0.0};
  const double* tau_past = c->tau_hist.n >= lag ? hist_back(&c->tau_hist, lag) : zero;
  double acc[N];
  measured_accel(c, g, acc);
  for (int i = 0; i < N; ++i) {
    o->n_hat[i] = tau_past[i] - g->m_bar[i] * acc[i];
    o->tau[i] = g->m_bar[i] * o->u[i] + o->n_hat[i];
  }
}

// ---- the type -------------------------------------------------------------------------------

static void core_reset(Core* c) {
  int depth = (c->cur.delay > 1 ? c->cur.delay : 1) + 2;
  c->q_hist.n = c->tau_hist.n = 0;
  c->q_hist.maxlen = c->tau_hist.maxlen = depth;
  memset(c->qdd_filtered, 0, sizeof c->qdd_filtered);
  c->has_pending = 0;
  c->seeded = 0;
  c->has_prev = 0;
  c->blend_left = 0;
}

static int Core_init(Core* c, PyObject* args, PyObject* kw) {
  static char* names[] = {"law", "blend_ticks", "applied_tolerance", NULL};
  PyObject* spec;
  int blend_ticks;
  double tolerance;
  if (!PyArg_ParseTupleAndKeywords(args, kw, "O!id", names, &PyTuple_Type, &spec, &blend_ticks, &tolerance)) return -1;
  if (parse_law(spec, &c->cur) < 0) return -1;
  c->blend_ticks = blend_ticks;
  c->tolerance = tolerance;
  core_reset(c);
  return 0;
}

static PyObject* Core_reset(Core* c, PyObject* Py_UNUSED(ignored)) {
  core_reset(c);
  Py_RETURN_NONE;
}

static PyObject* Core_set_blend_ticks(Core* c, PyObject* arg) {
  long v = PyLong_AsLong(arg);
  if (v == -1 && PyErr_Occurred()) return NULL;
  c->blend_ticks = (int)v;
  Py_RETURN_NONE;
}

static PyObject* Core_set_tolerance(Core* c, PyObject* arg) {
  double v = PyFloat_AsDouble(arg);
  if (v == -1.0 && PyErr_Occurred()) return NULL;
  c->tolerance = v;
  Py_RETURN_NONE;
}

// Controller.set_gains
static PyObject* Core_set_gains(Core* c, PyObject* spec) {
  Law g;
  if (!PyTuple_Check(spec)) {
    PyErr_SetString(PyExc_TypeError, "set_gains takes a law tuple");
    return NULL;
  }
  if (parse_law(spec, &g) < 0) return NULL;
  if (g.delay + 2 > c->q_hist.maxlen) c->q_hist.maxlen = c->tau_hist.maxlen = g.delay + 2;
  c->prev = c->cur;
  c->has_prev = 1;
  c->blend_left = c->blend_ticks;
  c->cur = g;
  Py_RETURN_NONE;
}

// Controller.hold
static void core_hold(Core* c) {
  hist_clear(&c->q_hist);
  hist_clear(&c->tau_hist);
  c->has_pending = 0;
  c->seeded = 0;
  memset(c->qdd_filtered, 0, sizeof c->qdd_filtered);
}

static PyObject* Core_hold(Core* c, PyObject* Py_UNUSED(ignored)) {
  core_hold(c);
  Py_RETURN_NONE;
}

// Controller.seed
static PyObject* Core_seed(Core* c, PyObject* arg) {
  double tau[N];
  if (read_doubles(arg, tau, N, "tau") < 0) return NULL;
  core_hold(c);
  hist_append(&c->tau_hist, tau);
  c->seeded = 1;
  Py_RETURN_NONE;
}

// Controller.update's step: the history, the law (blended during a gain change), the saturation.
// `applied` NULL: the controller's own previous command stands in.
static void core_step(Core* c, const double* q_d, const double* qd_d, const double* qdd_d, const double* q,
                      const double* qd, double* applied, Out* o) {
  hist_append(&c->q_hist, q);
  if (c->seeded) {
    c->seeded = 0;
  } else if (applied != NULL) {
    if (c->has_pending)  // the drive applied our command, to its resolution: take the command
      for (int i = 0; i < N; ++i)
        if (fabs(applied[i] - c->pending[i]) <= c->tolerance) applied[i] = c->pending[i];
    hist_append(&c->tau_hist, applied);
  } else if (c->has_pending) {
    hist_append(&c->tau_hist, c->pending);
  }
  law(c, &c->cur, q_d, qd_d, qdd_d, q, qd, o);
  if (c->blend_left > 0 && c->has_prev) {
    Out old;
    law(c, &c->prev, q_d, qd_d, qdd_d, q, qd, &old);
    double w = 1.0 - (double)c->blend_left / (double)(c->blend_ticks + 1);
    for (int i = 0; i < N; ++i) o->tau[i] = (1.0 - w) * old.tau[i] + w * o->tau[i];
    c->blend_left -= 1;
  }
  for (int i = 0; i < N; ++i) {
    double x = isfinite(o->tau[i]) ? o->tau[i] : 0.0;
    x = x >= c->cur.neg_limit[i] ? x : c->cur.neg_limit[i];  // np.maximum (no NaN left)
    o->tau[i] = x <= c->cur.limit[i] ? x : c->cur.limit[i];   // np.minimum
  }
  memcpy(c->pending, o->tau, sizeof o->tau);
  c->has_pending = 1;
}

// Controller.update: update(q_d, qd_d, qdd_d, q, qd, applied or None, out) writes tau, e, e_s, E,
// E_dot, N_hat, u (Output's fields; 7 x 4 float64, C order) into `out`.
static PyObject* Core_update(Core* c, PyObject* const* args, Py_ssize_t nargs) {
  if (nargs != 7) {
    PyErr_SetString(PyExc_TypeError, "update(q_d, qd_d, qdd_d, q, qd, applied, out)");
    return NULL;
  }
  double q_d[N], qd_d[N], qdd_d[N], q[N], qd[N], applied[N];
  if (read_doubles(args[0], q_d, N, "q_d") || read_doubles(args[1], qd_d, N, "qd_d") ||
      read_doubles(args[2], qdd_d, N, "qdd_d") || read_doubles(args[3], q, N, "q") || read_doubles(args[4], qd, N, "qd"))
    return NULL;
  int has_applied = args[5] != Py_None;
  if (has_applied && read_doubles(args[5], applied, N, "applied")) return NULL;
  Py_buffer view;
  if (writable_doubles(args[6], &view, 7 * N, "out") < 0) return NULL;
  Out o;
  core_step(c, q_d, qd_d, qdd_d, q, qd, has_applied ? applied : NULL, &o);
  memcpy(view.buf, &o, sizeof o);
  PyBuffer_Release(&view);
  Py_RETURN_NONE;
}

static void sample_rows(const double* t, Py_ssize_t n, const double* const a[3], double rel, double on_grid,
                        double* out);

// The node's steady tick in one call (ControllerNode.tick's compiled path; its Python path is the
// reference, test/test_control_core.py holds the two to the byte):
//   tick(plan, desired, q_min, q_max, q, qd, effort, holding, hold_mode, head, rows, cmd) -> clamped
// plan: (t, q, qd, qdd, rel, on_grid) to sample `desired` (3 x 4: q_d, qd_d, qdd_d) at rel, or None
//   when `desired` already holds the sample (a re-entry's blend);
// the sample is held at [q_min, q_max] as the node does (np.clip; rate and acceleration 0 where
//   outside); returns whether it was;
// holding (4, writable), hold_mode: 0 = drives off, keep it; 1 = record it, nothing known before
//   (0 stands in); 2 = record it: the effort where non-zero, the previous holding torque elsewhere;
// head: (now, tick index, controller code); rows (10 x 4, the controller state's values): head and
//   0.0, q_d, q, then update's seven rows (e .. tau) with applied = effort; cmd (4): tau.
static PyObject* Core_tick(Core* c, PyObject* const* args, Py_ssize_t nargs) {
  if (nargs != 12 || !PyTuple_Check(args[9]) || PyTuple_GET_SIZE(args[9]) != 3) {
    PyErr_SetString(PyExc_TypeError,
                    "tick(plan, desired, q_min, q_max, q, qd, effort, holding, hold_mode, head: (now, index, code), "
                    "rows, cmd)");
    return NULL;
  }
  double q_min[N], q_max[N], q[N], qd[N], effort[N], head[3];
  if (read_doubles(args[2], q_min, N, "q_min") || read_doubles(args[3], q_max, N, "q_max") ||
      read_doubles(args[4], q, N, "q") || read_doubles(args[5], qd, N, "qd") || read_doubles(args[6], effort, N, "effort"))
    return NULL;
  long hold_mode = PyLong_AsLong(args[8]);
  if (hold_mode == -1 && PyErr_Occurred()) return NULL;
  for (int i = 0; i < 3; ++i) {
    head[i] = PyFloat_AsDouble(PyTuple_GET_ITEM(args[9], i));
    if (head[i] == -1.0 && PyErr_Occurred()) return NULL;
  }
  Py_buffer bd, bh, br, bc, bp[4];
  int got = 0;
  PyObject* result = NULL;
  if (writable_doubles(args[1], &bd, 3 * N, "desired") < 0) return NULL;
  if (writable_doubles(args[7], &bh, N, "holding") < 0) goto release_d;
  if (writable_doubles(args[10], &br, 10 * N, "rows") < 0) goto release_h;
  if (writable_doubles(args[11], &bc, N, "cmd") < 0) goto release_r;
  double* desired = bd.buf;
  if (args[0] != Py_None) {  // sample the plan
    PyObject* plan = args[0];
    if (!PyTuple_Check(plan) || PyTuple_GET_SIZE(plan) != 6) {
      PyErr_SetString(PyExc_TypeError, "tick: plan is (t, q, qd, qdd, rel, on_grid) or None");
      goto release;
    }
    double rel = PyFloat_AsDouble(PyTuple_GET_ITEM(plan, 4)), on_grid = PyFloat_AsDouble(PyTuple_GET_ITEM(plan, 5));
    if (PyErr_Occurred()) goto release;
    if (isnan(rel)) {
      PyErr_SetString(PyExc_ValueError, "tick: time is NaN");
      goto release;
    }
    for (; got < 4; ++got)
      if (PyObject_GetBuffer(PyTuple_GET_ITEM(plan, got), &bp[got], PyBUF_C_CONTIGUOUS) < 0) goto release;
    Py_ssize_t n = bp[0].len / (Py_ssize_t)sizeof(double);
    if (n < 1 || bp[1].len != n * N * (Py_ssize_t)sizeof(double) || bp[2].len != bp[1].len || bp[3].len != bp[1].len) {
      PyErr_SetString(PyExc_ValueError, "tick: t (n) and q, qd, qdd (n x 4) float64");
      goto release;
    }
    const double* a[3] = {bp[1].buf, bp[2].buf, bp[3].buf};
    sample_rows(bp[0].buf, n, a, rel, on_grid, desired);
  }
  double *q_d = desired, *qd_d = desired + N, *qdd_d = desired + 2 * N;
  int clamped = 0;
  for (int i = 0; i < N; ++i) clamped |= q_d[i] < q_min[i] || q_d[i] > q_max[i];
  if (clamped) {  // np.clip on every joint (its NaN rule), then np.where(outside, 0.0, ...)
    for (int i = 0; i < N; ++i) {
      double v = q_d[i];
      int outside = v < q_min[i] || v > q_max[i];
      double x = isnan(v) ? v : (v > q_min[i] ? v : q_min[i]);
      q_d[i] = isnan(x) ? x : (x < q_max[i] ? x : q_max[i]);
      if (outside) qd_d[i] = qdd_d[i] = 0.0;
    }
  }
  double* hold = bh.buf;
  if (hold_mode != 0) {  // the drives' output, per joint, where known (0 = not known)
    for (int i = 0; i < N; ++i)
      if (effort[i] != 0.0) hold[i] = effort[i];
      else if (hold_mode == 1) hold[i] = 0.0;
  }
  double* rows = br.buf;
  rows[0] = head[0], rows[1] = head[1], rows[2] = head[2], rows[3] = 0.0;
  memcpy(rows + N, q_d, sizeof(double) * N);
  memcpy(rows + 2 * N, q, sizeof(double) * N);
  Out o;
  core_step(c, q_d, qd_d, qdd_d, q, qd, effort, &o);
  memcpy(rows + 3 * N, &o, sizeof o);
  memcpy(bc.buf, o.tau, sizeof o.tau);
  result = PyBool_FromLong(clamped);
release:
  for (int i = 0; i < got; ++i) PyBuffer_Release(&bp[i]);
  PyBuffer_Release(&bc);
release_r:
  PyBuffer_Release(&br);
release_h:
  PyBuffer_Release(&bh);
release_d:
  PyBuffer_Release(&bd);
  return result;
}

static PyMethodDef Core_methods[] = {
    {"update", (PyCFunction)(void (*)(void))Core_update, METH_FASTCALL,
     "update(q_d, qd_d, qdd_d, q, qd, applied | None, out): one tick into out (7 x 4)"},
    {"tick", (PyCFunction)(void (*)(void))Core_tick, METH_FASTCALL,
     "the node's steady tick: sample, limits, holding torque, update, both messages' values"},
    {"set_gains", (PyCFunction)Core_set_gains, METH_O, "take a new law, blending from the current one"},
    {"set_blend_ticks", (PyCFunction)Core_set_blend_ticks, METH_O, "Controller.blend_ticks"},
    {"set_tolerance", (PyCFunction)Core_set_tolerance, METH_O, "Controller.applied_tolerance"},
    {"hold", (PyCFunction)Core_hold, METH_NOARGS, "drop the estimator's past"},
    {"seed", (PyCFunction)Core_seed, METH_O, "re-enter with tau_{k-1} = tau"},
    {"reset", (PyCFunction)Core_reset, METH_NOARGS, "as new, with the current law"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject CoreType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "par4_control._control_core.Core",
    .tp_basicsize = sizeof(Core),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Controller.update's state and arithmetic (par4_control.controllers)",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Core_init,
    .tp_methods = Core_methods,
};

// ---- the reference and the joint state ------------------------------------------------------

// JointReference.sample at rel into out (3 x 4): t (n), a = q, qd, qdd (n x 4). Python's
// bisect.bisect_right on t.
static void sample_rows(const double* t, Py_ssize_t n, const double* const a[3], double rel, double on_grid,
                        double* out) {
  if (rel <= t[0] || rel >= t[n - 1]) {
    Py_ssize_t k = rel <= t[0] ? 0 : n - 1;
    for (int i = 0; i < N; ++i) {
      out[i] = a[0][k * N + i];
      out[N + i] = out[2 * N + i] = 0.0;
    }
  } else {
    Py_ssize_t lo = 0, hi = n;  // bisect_right: the first index with t[i] > rel
    while (lo < hi) {
      Py_ssize_t mid = (lo + hi) / 2;
      if (rel < t[mid]) hi = mid;
      else lo = mid + 1;
    }
    Py_ssize_t k = lo - 1;
    double span = t[k + 1] - t[k];
    double w = (rel - t[k]) / span;
    for (int f = 0; f < 3; ++f)
      for (int i = 0; i < N; ++i) {
        const double* col = a[f] + i;
        out[f * N + i] = w < on_grid           ? col[k * N]
                         : w > 1 - on_grid     ? col[(k + 1) * N]
                                               : (1 - w) * col[k * N] + w * col[(k + 1) * N];
      }
  }
}

// sample(t, q, qd, qdd, rel, on_grid, out): JointReference.sample at rel = now - t0 into out (3 x 4);
// t (n) and q, qd, qdd (n x 4) float64, C order. Python's bisect.bisect_right on t.
static PyObject* sample(PyObject* Py_UNUSED(self), PyObject* const* args, Py_ssize_t nargs) {
  if (nargs != 7) {
    PyErr_SetString(PyExc_TypeError, "sample(t, q, qd, qdd, rel, on_grid, out)");
    return NULL;
  }
  double rel = PyFloat_AsDouble(args[4]), on_grid = PyFloat_AsDouble(args[5]);
  if (PyErr_Occurred()) return NULL;
  if (isnan(rel)) {  // Python's bisect would run off the end (IndexError)
    PyErr_SetString(PyExc_ValueError, "sample: time is NaN");
    return NULL;
  }
  Py_buffer bt, b[3], bo;
  if (PyObject_GetBuffer(args[0], &bt, PyBUF_C_CONTIGUOUS) < 0) return NULL;
  Py_ssize_t n = bt.len / (Py_ssize_t)sizeof(double);
  int got = 0;
  for (; got < 3; ++got)
    if (PyObject_GetBuffer(args[1 + got], &b[got], PyBUF_C_CONTIGUOUS) < 0) break;
  PyObject* result = NULL;
  if (got < 3) goto done;
  if (n < 1 || b[0].len != n * N * (Py_ssize_t)sizeof(double) || b[1].len != b[0].len || b[2].len != b[0].len) {
    PyErr_SetString(PyExc_ValueError, "sample: t (n) and q, qd, qdd (n x 4) float64");
    goto done;
  }
  if (writable_doubles(args[6], &bo, 3 * N, "out") < 0) goto done;
  const double* t = bt.buf;
  const double* a[3] = {b[0].buf, b[1].buf, b[2].buf};
  double* out = bo.buf;
  sample_rows(t, n, a, rel, on_grid, out);
  PyBuffer_Release(&bo);
  result = Py_None;
  Py_INCREF(result);
done:
  for (int i = 0; i < got; ++i) PyBuffer_Release(&b[i]);
  PyBuffer_Release(&bt);
  return result;
}

// gather(raw, offsets, out): the 4 float64 (little-endian, as this machine stores them) at each
// byte offset of `offsets` in `raw` into out (len(offsets) x 4); True if every value is finite.
static PyObject* gather(PyObject* Py_UNUSED(self), PyObject* const* args, Py_ssize_t nargs) {
  if (nargs != 3 || !PyTuple_Check(args[1])) {
    PyErr_SetString(PyExc_TypeError, "gather(raw, offsets: tuple, out)");
    return NULL;
  }
  Py_ssize_t m = PyTuple_GET_SIZE(args[1]);
  Py_buffer br, bo;
  if (PyObject_GetBuffer(args[0], &br, PyBUF_SIMPLE) < 0) return NULL;
  if (writable_doubles(args[2], &bo, m * N, "out") < 0) {
    PyBuffer_Release(&br);
    return NULL;
  }
  int finite = 1;
  PyObject* result = NULL;
  for (Py_ssize_t j = 0; j < m; ++j) {
    Py_ssize_t at = PyLong_AsSsize_t(PyTuple_GET_ITEM(args[1], j));
    if (at == -1 && PyErr_Occurred()) goto done;
    if (at < 0 || at + (Py_ssize_t)sizeof(double) * N > br.len) {
      PyErr_SetString(PyExc_ValueError, "gather: offset past the end");
      goto done;
    }
    double* dst = (double*)bo.buf + j * N;
    memcpy(dst, (const char*)br.buf + at, sizeof(double) * N);
    for (int i = 0; i < N; ++i) finite &= isfinite(dst[i]) != 0;
  }
  result = PyBool_FromLong(finite);
done:
  PyBuffer_Release(&bo);
  PyBuffer_Release(&br);
  return result;
}

static PyMethodDef module_methods[] = {
    {"sample", (PyCFunction)(void (*)(void))sample, METH_FASTCALL, "JointReference.sample into out (3 x 4)"},
    {"gather", (PyCFunction)(void (*)(void))gather, METH_FASTCALL, "4-vectors of float64 at byte offsets"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT,
    .m_name = "_control_core",
    .m_doc = "The controller's tick in C (par4_control.controllers)",
    .m_size = -1,
    .m_methods = module_methods,
};

PyMODINIT_FUNC PyInit__control_core(void) {
  if (PyType_Ready(&CoreType) < 0) return NULL;
  PyObject* m = PyModule_Create(&module);
  if (m == NULL) return NULL;
  // Out's rows, for the Python to check (compiled._API: a build from before this order lacks it).
  if (PyModule_AddStringConstant(m, "OUTPUT_ORDER", "e e_s E E_dot N_hat u tau") < 0) {
    Py_DECREF(m);
    return NULL;
  }
  Py_INCREF(&CoreType);
  if (PyModule_AddObject(m, "Core", (PyObject*)&CoreType) < 0) {
    Py_DECREF(&CoreType);
    Py_DECREF(m);
    return NULL;
  }
  return m;
}
