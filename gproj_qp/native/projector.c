/*
 * gproj_qp native kernel: every task's generalized projector for a stack, in one call.
 *
 * The same algorithm as gproj_qp/projector.py (the basis-free form):
 *   P_i = I - sum_s coef[i, s] * Pi_f(S_s),
 * where S_s are the cumulative row sets of the plan and Pi_f(S) = V f(Sigma) V^T is the
 * spectral projector onto the span of the row-normalised rows of S, with f = 0 at or below
 * rtol, 1 above band (or above rtol if band <= rtol), a C1 smoothstep in between.
 *
 * The SVD is a one-sided Jacobi (Hestenes) orthogonalisation of the rows: rotating pairs
 * of rows until they are orthogonal leaves vectors whose norms are the singular values and
 * whose directions are the right singular vectors. It is accurate to high relative
 * precision, needs no LAPACK, and is fast at these sizes (k <= ~40 rows, n <= ~60).
 *
 * All matrices are row-major doubles. Returns 0 on success, a negative code on bad sizes.
 */
#include <math.h>
#include <string.h>

static double band_factor(double s, double rtol, double band) {
    if (band <= rtol) return s > rtol ? 1.0 : 0.0;
    double x = (s - rtol) / (band - rtol);
    if (x <= 0.0) return 0.0;
    if (x >= 1.0) return 1.0;
    return x * x * (3.0 - 2.0 * x);
}

static double dot(const double *a, const double *b, int n) {
    double s = 0.0;
    for (int k = 0; k < n; ++k) s += a[k] * b[k];
    return s;
}

/* rows (k x n, unit or zero on entry) are overwritten by orthogonal rows spanning the
 * same space. A row whose norm falls below 1e-14 is numerical noise left by an exactly
 * dependent row: it counts as zero and is not rotated any more (its relative
 * orthogonality would never converge). */
static void jacobi_rows(double *R, int k, int n) {
    const double eps = 1e-15, noise2 = 1e-28;
    double nrm[k > 0 ? k : 1]; /* squared row norms: recomputed each sweep, updated by each rotation */
    for (int sweep = 0; sweep < 60; ++sweep) {
        int rotated = 0;
        for (int p = 0; p < k; ++p) nrm[p] = dot(R + (size_t)p * n, R + (size_t)p * n, n);
        for (int p = 0; p < k - 1; ++p) {
            double *rp = R + (size_t)p * n;
            for (int q = p + 1; q < k; ++q) {
                double *rq = R + (size_t)q * n;
                double a = nrm[p], b = nrm[q];
                if (a <= noise2 || b <= noise2) continue;
                double c = dot(rp, rq, n);
                if (fabs(c) <= eps * sqrt(a * b)) continue;
                double zeta = (b - a) / (2.0 * c);
                double t = (zeta >= 0.0 ? 1.0 : -1.0) / (fabs(zeta) + sqrt(1.0 + zeta * zeta));
                double cs = 1.0 / sqrt(1.0 + t * t), sn = cs * t;
                for (int j = 0; j < n; ++j) {
                    double x = rp[j], y = rq[j];
                    rp[j] = cs * x - sn * y;
                    rq[j] = sn * x + cs * y;
                }
                /* the rotation that zeroes c moves t c of squared norm from row p to row q */
                nrm[p] = a - t * c;
                nrm[q] = b + t * c;
                rotated = 1;
            }
        }
        if (!rotated) break;
    }
}

/* More rows than columns (k > n): replace the k x n rows R by the n x n triangular factor
 * of R = Q T (Householder QR, from the left). The rows of T span the rows of R and have
 * the same singular values, so the Jacobi sweeps that follow rotate n rows, not k
 * (k (k-1) / 2 pairs per sweep down to n (n-1) / 2). Returns the new row count n. */
static int householder_rows(double *R, int k, int n) {
    for (int j = 0; j < n; ++j) {
        double nx = 0.0;
        for (int i = j; i < k; ++i) nx += R[(size_t)i * n + j] * R[(size_t)i * n + j];
        if (nx == 0.0) continue; /* column already zero below the diagonal and on it */
        nx = sqrt(nx);
        double x0 = R[(size_t)j * n + j];
        double alpha = x0 >= 0.0 ? -nx : nx; /* v = x - alpha e1, no cancellation */
        double v0 = x0 - alpha;
        double vtv = v0 * v0 + (nx * nx - x0 * x0);
        if (vtv <= 0.0) continue;
        double beta = 2.0 / vtv;
        R[(size_t)j * n + j] = alpha;
        for (int c = j + 1; c < n; ++c) {
            double s = v0 * R[(size_t)j * n + c];
            for (int i = j + 1; i < k; ++i) s += R[(size_t)i * n + j] * R[(size_t)i * n + c];
            s *= beta;
            R[(size_t)j * n + c] -= s * v0;
            for (int i = j + 1; i < k; ++i) R[(size_t)i * n + c] -= s * R[(size_t)i * n + j];
        }
        for (int i = j + 1; i < k; ++i) R[(size_t)i * n + j] = 0.0;
    }
    /* rows n..k-1 are now zero */
    for (int i = 1; i < n; ++i)
        for (int c = 0; c < i; ++c) R[(size_t)i * n + c] = 0.0;
    return n;
}

/* Whether the smallest singular value of the n x n upper-triangular T exceeds thr, by the
 * bound s_min = 1 / ||T^-1||_2 >= 1 / ||T^-1||_F (T^-1 by back substitution, column by
 * column; stops as soon as the bound fails). A false answer only means "not proven". */
static int well_conditioned(const double *T, int n, double thr) {
    double col[64];
    if (n > 64 || !(thr > 0.0)) return 0;
    const double limit = 1.0 / (thr * thr); /* ||T^-1||_F^2 must stay below */
    double fro = 0.0;
    for (int j = 0; j < n; ++j) { /* column j of T^-1: T x = e_j, x_i = 0 for i > j */
        for (int i = j; i >= 0; --i) {
            double s = (i == j) ? 1.0 : 0.0;
            for (int k = i + 1; k <= j; ++k) s -= T[(size_t)i * n + k] * col[k];
            const double d = T[(size_t)i * n + i];
            if (d == 0.0) return 0;
            col[i] = s / d;
            fro += col[i] * col[i];
        }
        if (!(fro < limit)) return 0;
    }
    return 1;
}

/* unit rows, negligible rows of a block set to zero (norm <= zero_tol * block's max) */
static void normalise_rows(const double *J, double *Jn, int m, int n, int nblocks, const int *block_start, double zero_tol) {
    for (int b = 0; b < nblocks; ++b) {
        double top = 0.0;
        for (int r = block_start[b]; r < block_start[b + 1]; ++r) {
            double nr = sqrt(dot(J + (size_t)r * n, J + (size_t)r * n, n));
            if (nr > top) top = nr;
        }
        for (int r = block_start[b]; r < block_start[b + 1]; ++r) {
            double nr = sqrt(dot(J + (size_t)r * n, J + (size_t)r * n, n));
            double *out = Jn + (size_t)r * n;
            if (top > 0.0 && nr > zero_tol * top) {
                for (int j = 0; j < n; ++j) out[j] = J[(size_t)r * n + j] / nr;
            } else {
                memset(out, 0, sizeof(double) * (size_t)n);
            }
        }
    }
    (void)m;
}

/* Pi_f of the rows listed in rows[0..k) of Jn, written into Pi (n x n); R is k x n work */
static void span_projector(const double *Jn, int n, const int *rows, int k, double rtol, double band, double *R, double *Pi) {
    int kk = 0;
    for (int i = 0; i < k; ++i) {
        const double *src = Jn + (size_t)rows[i] * n;
        if (dot(src, src, n) == 0.0) continue;
        memcpy(R + (size_t)kk * n, src, sizeof(double) * (size_t)n);
        ++kk;
    }
    memset(Pi, 0, sizeof(double) * (size_t)n * n);
    if (kk == 0) return;
    if (kk > n) {
        kk = householder_rows(R, kk, n);
        if (well_conditioned(R, n, band > rtol ? band : rtol)) {
            /* every singular value is above the band: f = 1 on all of R^n, Pi = I */
            for (int a = 0; a < n; ++a) Pi[(size_t)a * n + a] = 1.0;
            return;
        }
    }
    jacobi_rows(R, kk, n);
    for (int i = 0; i < kk; ++i) {
        const double *r = R + (size_t)i * n;
        double s2 = dot(r, r, n);
        if (s2 <= 1e-28) continue;
        double s = sqrt(s2);
        double f = band_factor(s, rtol, band);
        if (f == 0.0) continue;
        double w = f / s2;
        for (int a = 0; a < n; ++a) {
            double ra = w * r[a];
            for (int b = 0; b < n; ++b) Pi[(size_t)a * n + b] += ra * r[b];
        }
    }
}

/*
 * J: m x n stacked Jacobian; block_start: nblocks + 1 row offsets.
 * Plan: nsets cumulative sets, the rows of set s are set_rows[set_ptr[s] .. set_ptr[s+1]);
 * coef: nt x nsets. work: at least 2 m n + n n doubles. P: nt x n x n (output).
 */
int gproj_projectors(int m, int n, const double *J, int nblocks, const int *block_start, double zero_tol, int nsets,
                     const int *set_ptr, const int *set_rows, int nt, const double *coef, double rtol, double band,
                     double *work, double *P) {
    if (m <= 0 || n <= 0 || nblocks <= 0 || nt <= 0 || nsets < 0) return -1;
    double *Jn = work;
    double *R = work + (size_t)m * n;
    double *Pi = R + (size_t)m * n;
    for (int i = 0; i < nt; ++i) {
        double *Pk = P + (size_t)i * n * n;
        memset(Pk, 0, sizeof(double) * (size_t)n * n);
        for (int a = 0; a < n; ++a) Pk[(size_t)a * n + a] = 1.0;
    }
    if (nsets == 0) return 0;
    normalise_rows(J, Jn, m, n, nblocks, block_start, zero_tol);
    for (int s = 0; s < nsets; ++s) {
        int k = set_ptr[s + 1] - set_ptr[s];
        if (k > m) return -2;
        span_projector(Jn, n, set_rows + set_ptr[s], k, rtol, band, R, Pi);
        for (int i = 0; i < nt; ++i) {
            double c = coef[(size_t)i * nsets + s];
            if (c == 0.0) continue;
            double *Pk = P + (size_t)i * n * n;
            for (size_t e = 0; e < (size_t)n * n; ++e) Pk[e] -= c * Pi[e];
        }
    }
    return 0;
}

/*
 * Every task's projector straight from the priority matrix alpha (nt x nt, row-major):
 * for task i, the blocks j with alpha[i][j] > 0 sorted by decreasing weight; each distinct
 * weight a_l gives the cumulative set S_l = {j : alpha[i][j] >= a_l} (a bit mask of blocks)
 * with coefficient a_l - a_(l+1); equal sets of different tasks are projected once.
 * nt <= 64. work: 2 m n + n n doubles; iwork: 3 nt nt + m ints (+ nt nt doubles in dwork).
 */
int gproj_stack_projectors(int m, int n, int nt, const int *block_start, double zero_tol, double rtol, double band,
                           const double *J, const double *alpha, double *work, int *iwork, double *dwork, double *P) {
    if (m <= 0 || n <= 0 || nt <= 0 || nt > 64) return -1;
    double *Jn = work;
    double *R = work + (size_t)m * n;
    double *Pi = R + (size_t)m * n;
    unsigned long long *masks = (unsigned long long *)dwork; /* nt*nt entries, reuse of dwork */
    double *coefs = dwork + (size_t)nt * nt;                 /* nt*nt */
    int *owner = iwork;                                       /* nt*nt: task of entry e */
    int *order = iwork + (size_t)nt * nt;                     /* nt */
    int *rows = iwork + (size_t)nt * nt + nt;                 /* m */
    int nent = 0;
    for (int i = 0; i < nt; ++i) {
        double *Pk = P + (size_t)i * n * n;
        memset(Pk, 0, sizeof(double) * (size_t)n * n);
        for (int a = 0; a < n; ++a) Pk[(size_t)a * n + a] = 1.0;
        const double *row = alpha + (size_t)i * nt;
        int cnt = 0;
        for (int j = 0; j < nt; ++j)
            if (row[j] > 0.0) order[cnt++] = j;
        /* insertion sort by decreasing weight (nt is small) */
        for (int x = 1; x < cnt; ++x) {
            int v = order[x], y = x - 1;
            while (y >= 0 && row[order[y]] < row[v]) { order[y + 1] = order[y]; --y; }
            order[y + 1] = v;
        }
        unsigned long long mask = 0ULL;
        for (int x = 0; x < cnt; ++x) {
            mask |= 1ULL << order[x];
            double a_l = row[order[x]];
            if (x + 1 < cnt && row[order[x + 1]] == a_l) continue; /* same level: extend the set */
            double next = (x + 1 < cnt) ? row[order[x + 1]] : 0.0;
            masks[nent] = mask;
            coefs[nent] = a_l - next;
            owner[nent] = i;
            ++nent;
        }
    }
    if (nent == 0) return 0;
    normalise_rows(J, Jn, m, n, nt, block_start, zero_tol);
    for (int e = 0; e < nent; ++e) {
        if (masks[e] == 0ULL) continue; /* already projected with an equal set */
        unsigned long long mk = masks[e];
        int k = 0;
        for (int j = 0; j < nt; ++j)
            if (mk & (1ULL << j))
                for (int r = block_start[j]; r < block_start[j + 1]; ++r) rows[k++] = r;
        span_projector(Jn, n, rows, k, rtol, band, R, Pi);
        for (int f = e; f < nent; ++f) {
            if (masks[f] != mk) continue;
            double *Pk = P + (size_t)owner[f] * n * n;
            double c = coefs[f];
            for (size_t q = 0; q < (size_t)n * n; ++q) Pk[q] -= c * Pi[q];
            if (f != e) masks[f] = 0ULL;
        }
        masks[e] = 0ULL;
    }
    return 0;
}

/* N_j = I - Pi(rows of block j) (hard rank decision at rtol), for every block: nblocks x n x n */
int gproj_block_nullspaces(int m, int n, const double *J, int nblocks, const int *block_start, double zero_tol,
                           double rtol, double *work, int *rows, double *N) {
    if (m <= 0 || n <= 0 || nblocks <= 0) return -1;
    double *Jn = work;
    double *R = work + (size_t)m * n;
    double *Pi = R + (size_t)m * n;
    normalise_rows(J, Jn, m, n, nblocks, block_start, zero_tol);
    for (int b = 0; b < nblocks; ++b) {
        int k = block_start[b + 1] - block_start[b];
        for (int i = 0; i < k; ++i) rows[i] = block_start[b] + i;
        span_projector(Jn, n, rows, k, rtol, 0.0, R, Pi);
        double *Nb = N + (size_t)b * n * n;
        for (size_t e = 0; e < (size_t)n * n; ++e) Nb[e] = -Pi[e];
        for (int a = 0; a < n; ++a) Nb[(size_t)a * n + a] += 1.0;
    }
    return 0;
}

/*
 * Singular values and right singular vectors of every block's rows (not normalised):
 * block j's rows are orthogonalised by one-sided Jacobi in place of a copy; row r of V
 * is the unit right singular vector of singular value S[r] (0 and a zero row for a
 * dependent row). work: m n doubles.
 */
int gproj_block_svd(int m, int n, const double *J, int nblocks, const int *block_start, double *work, double *S,
                    double *V) {
    if (m <= 0 || n <= 0 || nblocks <= 0) return -1;
    memcpy(work, J, sizeof(double) * (size_t)m * n);
    double top = 0.0;
    for (int r = 0; r < m; ++r) {
        double nr = dot(J + (size_t)r * n, J + (size_t)r * n, n);
        if (nr > top) top = nr;
    }
    for (int b = 0; b < nblocks; ++b) {
        int k = block_start[b + 1] - block_start[b];
        double *R = work + (size_t)block_start[b] * n;
        /* scale to unit largest row so that the noise threshold is relative */
        double bt = 0.0;
        for (int i = 0; i < k; ++i) {
            double nr = dot(R + (size_t)i * n, R + (size_t)i * n, n);
            if (nr > bt) bt = nr;
        }
        double sc = bt > 0.0 ? 1.0 / sqrt(bt) : 0.0;
        for (int i = 0; i < k * n; ++i) R[i] *= sc;
        jacobi_rows(R, k, n);
        for (int i = 0; i < k; ++i) {
            int r = block_start[b] + i;
            double s2 = dot(R + (size_t)i * n, R + (size_t)i * n, n);
            if (s2 <= 1e-28 || sc == 0.0) {
                S[r] = 0.0;
                memset(V + (size_t)r * n, 0, sizeof(double) * (size_t)n);
                continue;
            }
            double s = sqrt(s2);
            S[r] = s / sc;
            for (int j = 0; j < n; ++j) V[(size_t)r * n + j] = R[(size_t)i * n + j] / s;
        }
    }
    (void)top;
    return 0;
}

/* The same two entry points with every argument in one struct (one ctypes argument:
 * the Python side builds the struct once and only updates what changes). */
typedef struct {
    int m, n, nblocks, nsets, nt;
    double zero_tol, rtol, band;
    const double *J;
    const int *block_start, *set_ptr, *set_rows;
    const double *coef;
    double *work;
    int *rows;
    double *out;
    const double *alpha;
    int *iwork;
    double *dwork;
} gproj_args;

int gproj_stack_projectors_s(const gproj_args *a) {
    return gproj_stack_projectors(a->m, a->n, a->nt, a->block_start, a->zero_tol, a->rtol, a->band, a->J, a->alpha,
                                  a->work, a->iwork, a->dwork, a->out);
}

int gproj_projectors_s(const gproj_args *a) {
    return gproj_projectors(a->m, a->n, a->J, a->nblocks, a->block_start, a->zero_tol, a->nsets, a->set_ptr, a->set_rows,
                            a->nt, a->coef, a->rtol, a->band, a->work, a->out);
}

int gproj_block_nullspaces_s(const gproj_args *a) {
    return gproj_block_nullspaces(a->m, a->n, a->J, a->nblocks, a->block_start, a->zero_tol, a->rtol, a->work, a->rows,
                                  a->out);
}

/* ------------------------------------------------------------------------------------ */
/* Command kernels: the analytical torque and the wrench formulation's QP, assembled in  */
/* one call (mirrors gproj_qp/controllers: same equations, same order of operations).   */

/* tau = g + sum_i P_i J_i^T W_i */
int gproj_analytical_torque(int n, int nt, const int *block_start, const double *P, const double *J, const double *W,
                            const double *g, double *v, double *tau) {
    for (int a = 0; a < n; ++a) tau[a] = g[a];
    for (int i = 0; i < nt; ++i) {
        for (int c = 0; c < n; ++c) v[c] = 0.0;
        for (int r = block_start[i]; r < block_start[i + 1]; ++r)
            for (int c = 0; c < n; ++c) v[c] += J[(size_t)r * n + c] * W[r];
        const double *Pi = P + (size_t)i * n * n;
        for (int a = 0; a < n; ++a) tau[a] += dot(Pi + (size_t)a * n, v, n);
    }
    return 0;
}

typedef struct {
    int n, nt;
    const int *block_start;
    const double *P, *J, *W, *g;
    double *v, *tau;
} gproj_analytical_args;

/* the same, one pointer to a prebuilt argument struct (one ctypes conversion per call) */
int gproj_analytical_torque_s(const gproj_analytical_args *a) {
    return gproj_analytical_torque(a->n, a->nt, a->block_start, a->P, a->J, a->W, a->g, a->v, a->tau);
}

typedef struct {
    int n, position, velocity, damped;
    const double *q, *dq, *qmin, *qmax, *a, *adt, *adt2, *two_a, *vmax;
    const int *finite_lo, *finite_hi;
    double dt, w, tau_v;
    double *lo, *hi;
} gproj_bounds_args;

/*
 * Joint acceleration bounds, the signed form of JointLimitBounds.acceleration_bounds
 * written operation for operation (same rounding): for the lower (s = -1) and the upper
 * (s = +1) limit, s ddq <= b with b the minimum of the viability bound, the damped
 * approach bound (if damped) and the velocity bound.
 */
int gproj_joint_bounds(const gproj_bounds_args *p) {
    for (int j = 0; j < p->n; ++j) {
        for (int r = 0; r < 2; ++r) {
            const double s = r ? 1.0 : -1.0;
            const double sdq = s * p->dq[j];
            double b = INFINITY;
            if (p->position) {
                if (r ? p->finite_hi[j] : p->finite_lo[j]) {
                    const double D = s * ((r ? p->qmax[j] : p->qmin[j]) - p->q[j]);
                    b = (sqrt(p->adt2[j] + p->two_a[j] * (D > 0.0 ? D : 0.0)) - p->adt[j] - sdq) / p->dt;
                    if (p->damped) {
                        double bd = p->w * p->w * D - 2.0 * p->w * sdq;
                        if (bd < -p->a[j]) bd = -p->a[j];
                        if (bd < b) b = bd;
                    }
                }
            }
            if (p->velocity) {
                const double bv = (p->vmax[j] - sdq) / p->tau_v;
                if (bv < b) b = bv;
            }
            if (r)
                p->hi[j] = b;
            else
                p->lo[j] = -b;
        }
    }
    return 0;
}

/* inverse of a symmetric positive definite n x n matrix (Cholesky); L: n n work */
static int spd_inverse(const double *A, int n, double *L, double *Ainv) {
    memset(L, 0, sizeof(double) * (size_t)n * n);
    for (int j = 0; j < n; ++j) {
        double d = A[(size_t)j * n + j];
        for (int k = 0; k < j; ++k) d -= L[(size_t)j * n + k] * L[(size_t)j * n + k];
        if (!(d > 0.0)) return -1;
        double ljj = sqrt(d);
        L[(size_t)j * n + j] = ljj;
        for (int i = j + 1; i < n; ++i) {
            double s = A[(size_t)i * n + j];
            for (int k = 0; k < j; ++k) s -= L[(size_t)i * n + k] * L[(size_t)j * n + k];
            L[(size_t)i * n + j] = s / ljj;
        }
    }
    /* Ainv = L^-T L^-1: solve column by column */
    for (int c = 0; c < n; ++c) {
        double *x = Ainv + (size_t)c * n; /* row c of Ainv (symmetric) */
        for (int i = 0; i < n; ++i) { /* forward: L y = e_c */
            double s = (i == c) ? 1.0 : 0.0;
            for (int k = 0; k < i; ++k) s -= L[(size_t)i * n + k] * x[k];
            x[i] = s / L[(size_t)i * n + i];
        }
        for (int i = n - 1; i >= 0; --i) { /* backward: L^T x = y */
            double s = x[i];
            for (int k = i + 1; k < n; ++k) s -= L[(size_t)k * n + i] * x[k];
            x[i] = s / L[(size_t)i * n + i];
        }
    }
    return 0;
}

typedef struct {
    int n, m, nt, build, has_tau_lim, has_bounds;
    const int *block_start;
    const double *J, *P, *W, *g, *Mt, *bias, *tau_lim, *lo, *hi, *factors, *user_w;
    double reg, slack_weight;
    /* outputs */
    double *G, *K, *Minv, *tau0, *ddq0, *a_free, *H, *gq, *C, *l, *u;
    int *feasible;
    double *work; /* n n + n */
} gproj_wrench_args;

/*
 * The wrench formulation: G = [P_i J_i^T], tau0 = g + G W, ddq0 = Mt^-1 (tau0 - bias),
 * feasibility against the torque limits and the joint acceleration bounds; if infeasible
 * or build != 0: K = Mt^-1 G, the QP over x = [w; s] (s: one slack per joint row):
 *   H = blkdiag(factor_i user_i (G_i^T K_i sym + reg * tr(J_i Mt^-1 J_i^T)/m_i I), slack I),
 *   g = -H_ww W, C = [[G, 0], [K, I]], l/u accordingly.
 * Returns 0, or -1 if Mt is not positive definite.
 */
int gproj_wrench_qp(const gproj_wrench_args *a) {
    const int n = a->n, m = a->m, nt = a->nt;
    double *L = a->work, *tmp = a->work + (size_t)n * n;
    if (spd_inverse(a->Mt, n, L, a->Minv) != 0) return -1;
    /* G = [P_i J_i^T] (n x m) */
    for (int i = 0; i < nt; ++i) {
        const double *Pi = a->P + (size_t)i * n * n;
        for (int r = a->block_start[i]; r < a->block_start[i + 1]; ++r) {
            const double *Jr = a->J + (size_t)r * n;
            for (int row = 0; row < n; ++row) a->G[(size_t)row * m + r] = dot(Pi + (size_t)row * n, Jr, n);
        }
    }
    for (int row = 0; row < n; ++row) a->tau0[row] = a->g[row] + dot(a->G + (size_t)row * m, a->W, m);
    for (int row = 0; row < n; ++row) tmp[row] = a->tau0[row] - a->bias[row];
    for (int row = 0; row < n; ++row) a->ddq0[row] = dot(a->Minv + (size_t)row * n, tmp, n);
    int ok = 1;
    if (a->has_tau_lim)
        for (int row = 0; row < n; ++row)
            if (fabs(a->tau0[row]) > a->tau_lim[row]) ok = 0;
    if (a->has_bounds)
        for (int row = 0; row < n; ++row)
            if (a->ddq0[row] < a->lo[row] || a->ddq0[row] > a->hi[row]) ok = 0;
    *a->feasible = ok;
    if (ok && !a->build) return 0;
    /* K = Minv G; a_free = ddq0 - K W */
    for (int row = 0; row < n; ++row)
        for (int c = 0; c < m; ++c) {
            double s = 0.0;
            for (int k = 0; k < n; ++k) s += a->Minv[(size_t)row * n + k] * a->G[(size_t)k * m + c];
            a->K[(size_t)row * m + c] = s;
        }
    for (int row = 0; row < n; ++row) a->a_free[row] = a->ddq0[row] - dot(a->K + (size_t)row * m, a->W, m);
    const int ns = a->has_bounds ? n : 0, nx = m + ns;
    memset(a->H, 0, sizeof(double) * (size_t)nx * nx);
    double wmax = 0.0;
    for (int i = 0; i < nt; ++i) {
        int r0 = a->block_start[i], r1 = a->block_start[i + 1], d = r1 - r0;
        double ref = 0.0; /* tr(J_i Minv J_i^T) */
        for (int r = r0; r < r1; ++r) {
            const double *Jr = a->J + (size_t)r * n;
            for (int p = 0; p < n; ++p) ref += Jr[p] * dot(a->Minv + (size_t)p * n, Jr, n);
        }
        double scale = ref / d;
        if (scale < 1e-12) scale = 1e-12;
        double f = a->factors[i] * a->user_w[i];
        for (int r = r0; r < r1; ++r)
            for (int c = r0; c < r1; ++c) {
                double t1 = 0.0, t2 = 0.0; /* (G^T K)[r][c] and [c][r] */
                for (int k = 0; k < n; ++k) {
                    t1 += a->G[(size_t)k * m + r] * a->K[(size_t)k * m + c];
                    t2 += a->G[(size_t)k * m + c] * a->K[(size_t)k * m + r];
                }
                double v = 0.5 * (t1 + t2) + (r == c ? a->reg * scale : 0.0);
                a->H[(size_t)r * nx + c] = f * v;
            }
        for (int r = r0; r < r1; ++r)
            if (a->H[(size_t)r * nx + r] > wmax) wmax = a->H[(size_t)r * nx + r];
    }
    for (int k = 0; k < ns; ++k) a->H[(size_t)(m + k) * nx + (m + k)] = a->slack_weight * wmax;
    for (int r = 0; r < m; ++r) a->gq[r] = -dot(a->H + (size_t)r * nx, a->W, m);
    for (int k = 0; k < ns; ++k) a->gq[m + k] = 0.0;
    int nc = (a->has_tau_lim ? n : 0) + ns;
    memset(a->C, 0, sizeof(double) * (size_t)nc * nx);
    int row0 = 0;
    if (a->has_tau_lim) {
        for (int row = 0; row < n; ++row) {
            memcpy(a->C + (size_t)row * nx, a->G + (size_t)row * m, sizeof(double) * (size_t)m);
            a->l[row] = -a->tau_lim[row] - a->g[row];
            a->u[row] = a->tau_lim[row] - a->g[row];
        }
        row0 = n;
    }
    for (int row = 0; row < ns; ++row) {
        double *Cr = a->C + (size_t)(row0 + row) * nx;
        memcpy(Cr, a->K + (size_t)row * m, sizeof(double) * (size_t)m);
        Cr[m + row] = 1.0;
        a->l[row0 + row] = a->lo[row] - a->a_free[row];
        a->u[row0 + row] = a->hi[row] - a->a_free[row];
    }
    return 0;
}

/* Cholesky solve of a small SPD system A x = b (A n x n); L: n n work; returns -1 if not PD */
static int spd_solve(const double *A, const double *b, int n, double *L, double *x) {
    memset(L, 0, sizeof(double) * (size_t)n * n);
    for (int j = 0; j < n; ++j) {
        double d = A[(size_t)j * n + j];
        for (int k = 0; k < j; ++k) d -= L[(size_t)j * n + k] * L[(size_t)j * n + k];
        if (!(d > 0.0)) return -1;
        double ljj = sqrt(d);
        L[(size_t)j * n + j] = ljj;
        for (int i = j + 1; i < n; ++i) {
            double s = A[(size_t)i * n + j];
            for (int k = 0; k < j; ++k) s -= L[(size_t)i * n + k] * L[(size_t)j * n + k];
            L[(size_t)i * n + j] = s / ljj;
        }
    }
    for (int i = 0; i < n; ++i) {
        double s = b[i];
        for (int k = 0; k < i; ++k) s -= L[(size_t)i * n + k] * x[k];
        x[i] = s / L[(size_t)i * n + i];
    }
    for (int i = n - 1; i >= 0; --i) {
        double s = x[i];
        for (int k = i + 1; k < n; ++k) s -= L[(size_t)k * n + i] * x[k];
        x[i] = s / L[(size_t)i * n + i];
    }
    return 0;
}

typedef struct {
    int n, m, nt, build, has_tau_lim, has_bounds;
    const int *block_start;
    const double *J, *P, *B, *w_task, *Mt, *bias, *tau_lim, *lo, *hi;
    double ns_reg, band, rtol, zero_tol, slack_weight;
    /* outputs */
    double *Hblk, *fblk, *y0, *ddq0, *tau0, *H, *gq, *C, *l, *u;
    int *feasible;
    double *work; /* 2 m n + 4 n n + 2 n doubles */
    int *rows;    /* m ints */
} gproj_dynamics_args;

/*
 * The dynamics formulation: per task, H_i = w_i (J_i^T J_i + sum_near (eps^2 - s^2) v v^T)
 * + ns_reg * (w_i tr(J_i^T J_i) / m_i) N_i and f_i = -w_i J_i^T b_i (b_i = a_i* - dJ_i dq),
 * y_i = H_i^-1 (-f_i); ddq0 = sum P_i y_i, tau0 = Mt ddq0 + bias; feasibility; and, if
 * infeasible or build != 0, the QP over x = [y; s]. Hblk (nt n n) and fblk (nt n) hold the
 * blocks. Returns 0, or -1 if a block Hessian is not positive definite.
 */
int gproj_dynamics_qp(const gproj_dynamics_args *a) {
    const int n = a->n, m = a->m, nt = a->nt;
    double *Jn = a->work;                      /* m n */
    double *R = Jn + (size_t)m * n;            /* m n */
    double *Pi = R + (size_t)m * n;            /* n n */
    double *L = Pi + (size_t)n * n;            /* n n */
    double *tmp = L + (size_t)n * n;           /* n */
    normalise_rows(a->J, Jn, m, n, nt, a->block_start, a->zero_tol);
    memset(a->ddq0, 0, sizeof(double) * (size_t)n);
    for (int i = 0; i < nt; ++i) {
        int r0 = a->block_start[i], r1 = a->block_start[i + 1], d = r1 - r0;
        double w = a->w_task[i];
        double *Hi = a->Hblk + (size_t)i * n * n;
        double *fi = a->fblk + (size_t)i * n;
        const double *Ji = a->J + (size_t)r0 * n;
        /* w J^T J and its trace */
        double tr = 0.0;
        for (int p = 0; p < n; ++p)
            for (int q = 0; q < n; ++q) {
                double s = 0.0;
                for (int r = 0; r < d; ++r) s += Ji[(size_t)r * n + p] * Ji[(size_t)r * n + q];
                Hi[(size_t)p * n + q] = w * s;
                if (p == q) tr += w * s;
            }
        /* N_i = I - Pi(normalised rows of the block), hard rank decision */
        for (int r = 0; r < d; ++r) a->rows[r] = r0 + r;
        span_projector(Jn, n, a->rows, d, a->rtol, 0.0, R, Pi);
        double scale = tr / d;
        if (scale < 1e-12) scale = 1e-12;
        double c = a->ns_reg * scale;
        for (int p = 0; p < n; ++p)
            for (int q = 0; q < n; ++q) Hi[(size_t)p * n + q] += c * ((p == q ? 1.0 : 0.0) - Pi[(size_t)p * n + q]);
        /* selective damping of near-singular directions (singular values of the block) */
        if (a->band > 0.0) {
            memcpy(R, Ji, sizeof(double) * (size_t)d * n);
            double bt = 0.0;
            for (int r = 0; r < d; ++r) {
                double nr = dot(R + (size_t)r * n, R + (size_t)r * n, n);
                if (nr > bt) bt = nr;
            }
            double sc = bt > 0.0 ? 1.0 / sqrt(bt) : 0.0;
            for (int e = 0; e < d * n; ++e) R[e] *= sc;
            jacobi_rows(R, d, n);
            double smax = 0.0;
            for (int r = 0; r < d; ++r) {
                double s2 = dot(R + (size_t)r * n, R + (size_t)r * n, n);
                double s = (s2 <= 1e-28 || sc == 0.0) ? 0.0 : sqrt(s2) / sc;
                if (s > smax) smax = s;
            }
            double eps = a->band * smax;
            for (int r = 0; r < d; ++r) {
                double *v = R + (size_t)r * n;
                double s2 = dot(v, v, n);
                if (s2 <= 1e-28 || sc == 0.0) continue;
                double s = sqrt(s2) / sc;
                if (!(s > 0.0 && s < eps)) continue;
                double lam2 = (eps * eps - s * s) * w / s2; /* v is not unit: divide by |v|^2 */
                for (int p = 0; p < n; ++p)
                    for (int q = 0; q < n; ++q) Hi[(size_t)p * n + q] += lam2 * v[p] * v[q];
            }
        }
        /* f_i = -w J^T b */
        const double *bi = a->B + r0;
        for (int p = 0; p < n; ++p) {
            double s = 0.0;
            for (int r = 0; r < d; ++r) s += Ji[(size_t)r * n + p] * bi[r];
            fi[p] = -w * s;
            tmp[p] = -fi[p];
        }
        double *yi = a->y0 + (size_t)i * n;
        if (spd_solve(Hi, tmp, n, L, yi) != 0) return -1;
        const double *Pk = a->P + (size_t)i * n * n;
        for (int p = 0; p < n; ++p) a->ddq0[p] += dot(Pk + (size_t)p * n, yi, n);
    }
    for (int p = 0; p < n; ++p) a->tau0[p] = dot(a->Mt + (size_t)p * n, a->ddq0, n) + a->bias[p];
    int ok = 1;
    if (a->has_tau_lim)
        for (int p = 0; p < n; ++p)
            if (fabs(a->tau0[p]) > a->tau_lim[p]) ok = 0;
    if (a->has_bounds)
        for (int p = 0; p < n; ++p)
            if (a->ddq0[p] < a->lo[p] || a->ddq0[p] > a->hi[p]) ok = 0;
    *a->feasible = ok;
    if (ok && !a->build) return 0;
    const int ny = nt * n, ns = a->has_bounds ? n : 0, nx = ny + ns;
    memset(a->H, 0, sizeof(double) * (size_t)nx * nx);
    double hmax = 0.0;
    for (int i = 0; i < nt; ++i) {
        const double *Hi = a->Hblk + (size_t)i * n * n;
        for (int p = 0; p < n; ++p) {
            memcpy(a->H + (size_t)(i * n + p) * nx + i * n, Hi + (size_t)p * n, sizeof(double) * (size_t)n);
            if (Hi[(size_t)p * n + p] > hmax) hmax = Hi[(size_t)p * n + p];
            a->gq[i * n + p] = a->fblk[(size_t)i * n + p];
        }
    }
    for (int k = 0; k < ns; ++k) {
        a->H[(size_t)(ny + k) * nx + ny + k] = a->slack_weight * hmax;
        a->gq[ny + k] = 0.0;
    }
    int nc = (a->has_tau_lim ? n : 0) + ns;
    memset(a->C, 0, sizeof(double) * (size_t)nc * nx);
    int row0 = 0;
    if (a->has_tau_lim) {
        for (int p = 0; p < n; ++p) { /* row p of Mt S: sum_k Mt[p][k] P_i[k][:] */
            for (int i = 0; i < nt; ++i) {
                const double *Pk = a->P + (size_t)i * n * n;
                for (int q = 0; q < n; ++q) {
                    double s = 0.0;
                    for (int k = 0; k < n; ++k) s += a->Mt[(size_t)p * n + k] * Pk[(size_t)k * n + q];
                    a->C[(size_t)p * nx + i * n + q] = s;
                }
            }
            a->l[p] = -a->tau_lim[p] - a->bias[p];
            a->u[p] = a->tau_lim[p] - a->bias[p];
        }
        row0 = n;
    }
    for (int p = 0; p < ns; ++p) {
        double *Cr = a->C + (size_t)(row0 + p) * nx;
        for (int i = 0; i < nt; ++i)
            memcpy(Cr + i * n, a->P + (size_t)i * n * n + (size_t)p * n, sizeof(double) * (size_t)n);
        Cr[ny + p] = 1.0;
        a->l[row0 + p] = a->lo[p];
        a->u[row0 + p] = a->hi[p];
    }
    return 0;
}
