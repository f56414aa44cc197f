/* The semismooth Newton loop of semismooth_newton.py (ssn_solve) and the interior point's loop of
 * interior_point.py (ip_solve, at the end of this file), in C, for MCPs whose F (with its
 * Fischer-Burmeister values) and Newton matrix are compiled CasADi functions.
 *
 * compiled_newton.py appends this file to CasADi's C code of the sparse-QR solve of one
 * Jacobian pattern (the function `ssn_qr`) and calls ssn_solve through ctypes with pointers
 * to the MCP's compiled functions. It runs the Python loop's main path with the same
 * arithmetic (the same compiled evaluations and QR, the same tests in the same order):
 * natural-residual test and the exact-bounds check, the shared iteration and time limits,
 * the patience test, the Newton direction, the descent test, the nonmonotone Armijo line
 * search and the divergence test. Where the Python loop would take a rare branch (a QR that
 * fails or is inaccurate: the regularization ladder; a direction that fails the descent
 * test: Levenberg-Marquardt) it stops with SSN_HANDBACK and the Python loop goes on from
 * the current point. Sums (merits, slopes, the merit gradient) run in C's order, not numpy's,
 * so their last bits, and in rare ties a line-search decision, can differ.
 */
#include <math.h>
#include <string.h>
#include <time.h>

typedef long long ssn_int;
/* Room for the argument and result pointers of each compiled function (its sz_arg, sz_res:
 * checked by compiled_newton.py) */
#define SSN_SLOTS 16
typedef int (*ssn_fn)(const double** arg, double** res, ssn_int* iw, double* w, int mem);

enum { SSN_SOLVED = 0, SSN_MAX_ITERATIONS, SSN_TIME_LIMIT, SSN_STALLED_STAGE, SSN_STALLED_PATIENCE,
       SSN_STALLED_GRADIENT, SSN_STALLED_LINE_SEARCH, SSN_DIVERGED, SSN_NONFINITE, SSN_HANDBACK };

typedef struct {
  /* the problem: n variables, bounds, theta, and the compiled functions with their work arrays */
  ssn_int n, nnz;
  const double *lb, *ub, *theta;
  ssn_fn fb;   /* (z, theta) -> (F, Phi, da, db) */
  ssn_fn jac;  /* (z, theta, r, d) -> nonzeros of diag(r) J + diag(d), CSC order */
  ssn_int *fb_iw, *jac_iw, *qr_iw;
  double *fb_w, *jac_w, *qr_w;
  const ssn_int *colptr, *row;   /* the Newton matrix's CSC pattern */
  const ssn_int *nzmap, *perm;   /* QR: permuted nonzero k is nonzero nzmap[k]; row/col i is perm[i] */
  /* options (semismooth_newton's) */
  double tol, armijo, rho, power, min_step, divergence;
  ssn_int memory, patience, max_iter, stage_iter;  /* max_iter: iterations left; stage_iter < 0: none */
  /* the shared limits: CLOCK_MONOTONIC seconds (Python's perf_counter), updated on return */
  double time_limit, start, last, longest;
  /* scratch: 14 n + 2 nnz doubles */
  double *work;
  /* out */
  ssn_int iterations;
} ssn_problem;

int ssn_qr(const double** arg, double** res, ssn_int* iw, double* w, int mem);

static double ssn_now(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double) ts.tv_sec + 1e-9 * (double) ts.tv_nsec;
}

static int ssn_finite(const double* x, ssn_int n) {
  for (ssn_int i = 0; i < n; ++i) if (!isfinite(x[i])) return 0;
  return 1;
}

static double ssn_dot(const double* x, const double* y, ssn_int n) {
  double s = 0.0;
  for (ssn_int i = 0; i < n; ++i) s += x[i] * y[i];
  return s;
}

/* ||z - clip(z - F, lb, ub)||_inf, inf if it is not finite */
static double ssn_natural(const ssn_problem* p, const double* z, const double* F) {
  double m = 0.0;
  for (ssn_int i = 0; i < p->n; ++i) {
    double s = z[i] - F[i];
    if (s < p->lb[i]) s = p->lb[i];
    if (s > p->ub[i]) s = p->ub[i];
    double a = fabs(s - z[i]);
    if (!isfinite(a)) return INFINITY;  /* NaN and inf both count as inf */
    if (a > m) m = a;
  }
  return m;
}

static int ssn_eval_fb(ssn_problem* p, const double* z, double* F, double* Phi, double* da, double* db) {
  const double* arg[SSN_SLOTS] = {z, p->theta};
  double* res[SSN_SLOTS] = {F, Phi, da, db};
  if (p->fb(arg, res, p->fb_iw, p->fb_w, 0) != 0) {
    for (ssn_int i = 0; i < p->n; ++i) F[i] = Phi[i] = da[i] = db[i] = NAN;
    return 0;
  }
  return ssn_finite(F, p->n);
}

/* x = A^{-1} rhs by the QR of the permuted A (nonzeros A; Ap, b, xp: scratch), accepted as
 * NewtonSystem.solve accepts it: ||A x - rhs||_inf <= 1e-6 (1 + ||rhs||_inf) and x finite. */
static int ssn_linear_solve(ssn_problem* p, const double* A, double* Ap, const double* rhs, double* b,
                            double* xp, double* x) {
  double bmax = 0.0, qres = INFINITY;
  for (ssn_int k = 0; k < p->nnz; ++k) Ap[k] = A[p->nzmap[k]];
  for (ssn_int i = 0; i < p->n; ++i) {
    b[i] = rhs[p->perm[i]];
    if (fabs(rhs[i]) > bmax) bmax = fabs(rhs[i]);
  }
  const double* arg[SSN_SLOTS] = {Ap, b};
  double* res[SSN_SLOTS] = {xp, &qres};
  if (ssn_qr(arg, res, p->qr_iw, p->qr_w, 0) != 0) return 0;
  if (!(qres <= 1e-6 * (1.0 + bmax))) return 0;
  for (ssn_int i = 0; i < p->n; ++i) x[p->perm[i]] = xp[i];
  return ssn_finite(x, p->n);
}

static void ssn_tick(ssn_problem* p) {
  double now = ssn_now();
  if (now - p->last > p->longest) p->longest = now - p->last;
  p->last = now;
  p->iterations += 1;
}

/* Runs from z (in: the start, out: the last point); F: out, F at z. Returns an SSN_ status. */
int ssn_solve(ssn_problem* p, double* z, double* F) {
  const ssn_int n = p->n;
  double *Phi = p->work, *da = Phi + n, *db = da + n, *Ft = db + n, *Phit = Ft + n, *dat = Phit + n,
         *dbt = dat + n, *d = dbt + n, *grad = d + n, *zt = grad + n, *b = zt + n, *x = b + n,
         *Fc = x + n, *hist = Fc + n, *A = hist + n, *Ap = A + p->nnz;
  ssn_int nhist = 0, since_best = 0;
  double best = INFINITY;
  p->iterations = 0;
  if (p->memory > n) return SSN_HANDBACK;  /* (the history lives in n doubles) */
  if (!ssn_eval_fb(p, z, F, Phi, da, db)) return SSN_NONFINITE;
  double psi = 0.5 * ssn_dot(Phi, Phi, n);
  hist[nhist++] = psi;
  for (;;) {
    double nat = ssn_natural(p, z, F);
    if (nat <= p->tol) {
      int inside = 1;
      for (ssn_int i = 0; i < n; ++i) {
        double c = z[i] < p->lb[i] ? p->lb[i] : (z[i] > p->ub[i] ? p->ub[i] : z[i]);
        if (c != z[i]) inside = 0;
        zt[i] = c;
      }
      if (inside) return SSN_SOLVED;
      ssn_eval_fb(p, zt, Fc, Phit, dat, dbt);
      if (ssn_natural(p, zt, Fc) <= p->tol) {
        memcpy(z, zt, n * sizeof(double));
        memcpy(F, Fc, n * sizeof(double));
        return SSN_SOLVED;
      }
    }
    if (p->iterations >= p->max_iter) return SSN_MAX_ITERATIONS;
    if (ssn_now() - p->start + p->longest >= p->time_limit) return SSN_TIME_LIMIT;
    if (p->stage_iter >= 0 && p->iterations >= p->stage_iter) return SSN_STALLED_STAGE;
    if (nat < 0.9 * best) {
      best = nat;
      since_best = 0;
    } else if (since_best >= p->patience) {
      return SSN_STALLED_PATIENCE;
    }
    since_best += 1;
    /* the Newton matrix A = diag(db) J + diag(da), the merit gradient A' Phi */
    {
      const double* arg[SSN_SLOTS] = {z, p->theta, db, da};
      double* res[SSN_SLOTS] = {A};
      if (p->jac(arg, res, p->jac_iw, p->jac_w, 0) != 0) return SSN_HANDBACK;
    }
    int any = 0;
    for (ssn_int j = 0; j < n; ++j) {
      double s = 0.0;
      for (ssn_int k = p->colptr[j]; k < p->colptr[j + 1]; ++k) s += A[k] * Phi[p->row[k]];
      grad[j] = s;
      if (s != 0.0) any = 1;
    }
    if (!any) return SSN_STALLED_GRADIENT;
    /* the direction: A d = -Phi (zt: free scratch until the line search) */
    for (ssn_int i = 0; i < n; ++i) zt[i] = -Phi[i];
    if (!ssn_linear_solve(p, A, Ap, zt, b, x, d)) return SSN_HANDBACK;
    double slope = ssn_dot(grad, d, n);
    if (!(slope <= -p->rho * pow(ssn_dot(d, d, n), 0.5 * p->power))) return SSN_HANDBACK;
    /* nonmonotone Armijo line search on psi = 0.5 ||Phi||^2 */
    double reference = hist[0], t = 1.0, psit = 0.0;
    for (ssn_int k = 1; k < nhist; ++k) if (hist[k] > reference) reference = hist[k];
    for (;;) {
      for (ssn_int i = 0; i < n; ++i) zt[i] = z[i] + t * d[i];
      if (ssn_eval_fb(p, zt, Ft, Phit, dat, dbt)) {
        psit = 0.5 * ssn_dot(Phit, Phit, n);
        if (psit <= reference + p->armijo * t * slope) break;
      }
      t *= 0.5;
      if (t < p->min_step) return SSN_STALLED_LINE_SEARCH;
    }
    ssn_tick(p);
    memcpy(z, zt, n * sizeof(double));
    memcpy(F, Ft, n * sizeof(double));
    memcpy(Phi, Phit, n * sizeof(double));
    memcpy(da, dat, n * sizeof(double));
    memcpy(db, dbt, n * sizeof(double));
    psi = psit;
    if (nhist < p->memory) {
      hist[nhist++] = psi;
    } else {
      memmove(hist, hist + 1, (nhist - 1) * sizeof(double));
      hist[nhist - 1] = psi;
    }
    double zmax = 0.0;
    for (ssn_int i = 0; i < n; ++i) if (fabs(z[i]) > zmax) zmax = fabs(z[i]);
    if (zmax > p->divergence) return SSN_DIVERGED;
  }
}

/* ---------------------------------------------------------------------------------------------
 * The primal-dual interior point of interior_point.py, its loop from the start point on (the
 * Python side computes the interior start, F there and the first multipliers): the same
 * arithmetic element by element, the same eps updates (the tightening factors 1 - exp(-t k)
 * come precomputed from numpy), the same tests and limits. A Newton matrix that the QR does not
 * solve (the regularization ladder's case) hands back with the state to go on from.
 */
enum { IP_SOLVED = 0, IP_MAX_ITERATIONS, IP_TIME_LIMIT, IP_STALLED, IP_STALL_DIVERGED, IP_NONFINITE,
       IP_DIVERGED, IP_HANDBACK };

typedef struct {
  double eps, tau, eta, loosening, stall_divergence, best;
  ssn_int max_inner, inner, since_best, patience;
  const double* cut;  /* cut[k] = 1 - exp(-tightening k), k = 0..max_inner */
  double* w;          /* 2n multipliers: lower bounds, then upper bounds (0 where no bound) */
  double* work;       /* 20 n + 2 nnz doubles */
} ip_state;

static double ip_gap(const ssn_problem* p, const double* z, ssn_int i) {
  ssn_int n = p->n;
  if (i < n) return isfinite(p->lb[i]) ? z[i] - p->lb[i] : 1.0;
  return isfinite(p->ub[i - n]) ? p->ub[i - n] - z[i - n] : 1.0;
}

static double ip_mask(const ssn_problem* p, ssn_int i) {
  return (i < p->n ? isfinite(p->lb[i]) : isfinite(p->ub[i - p->n])) ? 1.0 : 0.0;
}

static double ip_amax(const double* v, ssn_int n) {
  double m = 0.0;
  for (ssn_int i = 0; i < n; ++i) if (fabs(v[i]) > m || isnan(v[i])) m = isnan(v[i]) ? NAN : fabs(v[i]);
  return m;
}

/* largest step in (0, 1] with v + a dv >= (1 - tau) v for positive v */
static double ip_fraction(const double* v, const double* dv, ssn_int m, double tau) {
  int any = 0;
  double r = INFINITY;
  for (ssn_int i = 0; i < m; ++i) {
    if (dv[i] < 0) {
      double q = v[i] / -dv[i];
      if (!any || q < r) r = q;
      any = 1;
    }
  }
  if (!any) return 1.0;
  double a = tau * r;
  return a < 1.0 ? a : 1.0;
}

int ip_solve(ssn_problem* p, ip_state* s, double* z, double* F) {
  const ssn_int n = p->n, m = 2 * n;
  double *r = s->work, *rhs = r + n, *dz = rhs + n, *zn = dz + n, *Fn = zn + n, *Phi = Fn + n,
         *da = Phi + n, *db = da + n, *b = db + n, *x = b + n, *ones = x + n, *diag = ones + n,
         *gap = diag + n, *comp = gap + m, *dgap = comp + m, *dw = dgap + m, *A = dw + m, *Ap = A + p->nnz;
  double* w = s->w;
  p->iterations = 0;
  for (ssn_int i = 0; i < n; ++i) ones[i] = 1.0;
  for (ssn_int i = 0; i < m; ++i) gap[i] = ip_gap(p, z, i);
  for (;;) {
    double nat = ssn_natural(p, z, F);
    if (nat <= p->tol) return IP_SOLVED;
    if (p->iterations >= p->max_iter) return IP_MAX_ITERATIONS;
    if (ssn_now() - p->start + p->longest >= p->time_limit) return IP_TIME_LIMIT;
    if (nat < 0.9 * s->best) {
      s->best = nat;
      s->since_best = 0;
    } else if (s->since_best >= s->patience) {
      double size = ip_amax(z, n), sw = ip_amax(w, m);
      if (sw > size) size = sw;  /* Python's max() */
      return size > s->stall_divergence ? IP_STALL_DIVERGED : IP_STALLED;
    }
    s->since_best += 1;
    double kkt = 0.0;
    for (ssn_int i = 0; i < n; ++i) r[i] = F[i] - (w[i] - w[i + n]);
    for (ssn_int i = 0; i < m; ++i) comp[i] = gap[i] * w[i] - s->eps * ip_mask(p, i);
    {
      double a = ip_amax(r, n), c = ip_amax(comp, m);
      kkt = c > a ? c : a;  /* Python's max() */
    }
    if (kkt <= s->eps || s->inner >= s->max_inner) {
      if (kkt <= s->eps) {
        double e = s->eps * s->cut[s->inner > 1 ? s->inner : 1], floor = 1e-3 * p->tol * p->tol;
        s->eps = e > floor ? e : floor;
      } else {
        double e = s->eps * (1.0 + s->loosening);
        s->eps = e < 1.0 ? e : 1.0;
      }
      s->inner = 0;
      for (ssn_int i = 0; i < m; ++i) comp[i] = gap[i] * w[i] - s->eps * ip_mask(p, i);
    }
    /* reduced Newton system: (J + diag(q_l + q_u) + eta I) dz = cg_u - cg_l - r */
    for (ssn_int i = 0; i < n; ++i) {
      double ql = w[i] / gap[i], qu = w[i + n] / gap[i + n];
      double d = ql + qu;
      diag[i] = s->eta != 0.0 ? d + s->eta : d;
      rhs[i] = comp[i + n] / gap[i + n] - comp[i] / gap[i] - r[i];
    }
    {
      const double* arg[SSN_SLOTS] = {z, p->theta, ones, diag};
      double* res[SSN_SLOTS] = {A};
      if (p->jac(arg, res, p->jac_iw, p->jac_w, 0) != 0) return IP_HANDBACK;
    }
    if (!ssn_linear_solve(p, A, Ap, rhs, b, x, dz)) return IP_HANDBACK;
    for (ssn_int i = 0; i < m; ++i) {
      double mask = ip_mask(p, i);
      dgap[i] = (i < n ? dz[i] : -dz[i - n]) * mask;
      dw[i] = (-comp[i] - w[i] * dgap[i]) / gap[i];
    }
    double a_b = ip_fraction(gap, dgap, m, s->tau), a_w = ip_fraction(w, dw, m, s->tau);
    for (ssn_int i = 0; i < n; ++i) {
      int bounded = isfinite(p->lb[i]) || isfinite(p->ub[i]);
      zn[i] = z[i] + (bounded ? a_b : a_w) * dz[i];
    }
    int finite = ssn_eval_fb(p, zn, Fn, Phi, da, db);
    ssn_tick(p);
    s->inner += 1;
    if (!finite) return IP_NONFINITE;
    memcpy(z, zn, n * sizeof(double));
    memcpy(F, Fn, n * sizeof(double));
    for (ssn_int i = 0; i < m; ++i) w[i] += a_w * dw[i];
    for (ssn_int i = 0; i < m; ++i) gap[i] = ip_gap(p, z, i);
    double size = ip_amax(z, n), sw = ip_amax(w, m);
    if (sw > size) size = sw;  /* Python's max() */
    if (size > p->divergence) return IP_DIVERGED;
  }
}
