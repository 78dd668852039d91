/*
 * gproj_qp native kernel, whole control cycle: the robot model, the task terms, the
 * projectors and the command in one call (no Python between the stages).
 *
 * This file is the root of a unity build: it includes projector.c (the projector and
 * command kernels) and adds
 *
 *   gproj_model:  forward kinematics, joint axes, g(q), and (if asked) M(q) and
 *                 h(q, dq) = C(q, dq) dq + g(q) of a serial chain of 1-DoF revolute or
 *                 prismatic joints, in the world frame (spatial vectors at the world
 *                 origin: composite-rigid-body M, recursive Newton-Euler h, a first-moment
 *                 sum for g). The parameters are read from the Pinocchio model, and the
 *                 results equal Pinocchio's to rounding (tested).
 *   gproj_tasks:  errors, rates, Jacobians (LOCAL_WORLD_ALIGNED), PD wrenches and (for
 *                 the dynamics formulation) desired accelerations and drifts dJ dq of
 *                 joint-posture tasks and frame tasks (position, orientation, pose).
 *   gproj_cycle:  model -> tasks -> gproj_stack_projectors -> the analytical torque, or
 *                 the joint bounds and the wrench (or dynamics) formulation's
 *                 unconstrained optimum, feasibility test and, if needed, its QP (which
 *                 the solver then solves).
 *
 * Row-major doubles throughout; 3 x 3 rotations as 9 doubles.
 */
#include "projector.c"

/* --------------------------------------------------------------------- 3-D helpers */
static void m3mul(const double *A, const double *B, double *C) { /* C = A B */
    for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 3; ++c)
            C[3 * r + c] = A[3 * r] * B[c] + A[3 * r + 1] * B[3 + c] + A[3 * r + 2] * B[6 + c];
}
static void m3vec(const double *A, const double *x, double *y) { /* y = A x */
    for (int r = 0; r < 3; ++r) y[r] = A[3 * r] * x[0] + A[3 * r + 1] * x[1] + A[3 * r + 2] * x[2];
}
static void cross3(const double *a, const double *b, double *c) {
    c[0] = a[1] * b[2] - a[2] * b[1];
    c[1] = a[2] * b[0] - a[0] * b[2];
    c[2] = a[0] * b[1] - a[1] * b[0];
}
static double dot3(const double *a, const double *b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

/* rotation by angle q about the unit axis u (Rodrigues) */
static void axis_rotation(const double *u, double q, double *R) {
    const double c = cos(q), s = sin(q), v = 1.0 - c;
    R[0] = c + v * u[0] * u[0];
    R[1] = v * u[0] * u[1] - s * u[2];
    R[2] = v * u[0] * u[2] + s * u[1];
    R[3] = v * u[1] * u[0] + s * u[2];
    R[4] = c + v * u[1] * u[1];
    R[5] = v * u[1] * u[2] - s * u[0];
    R[6] = v * u[2] * u[0] - s * u[1];
    R[7] = v * u[2] * u[1] + s * u[0];
    R[8] = c + v * u[2] * u[2];
}

/* ------------------------------------------------------------------------- model */
typedef struct {
    int n;        /* joints: q, dq in R^n, joint k's parent is joint k - 1 (k = 0: the world) */
    int dynamics; /* 1: also M and h */
    const int *jtype;                  /* n: 0 revolute, 1 prismatic */
    const double *Rp, *pp, *axis;      /* joint placement in its parent (n x 9, n x 3); axis in the joint frame */
    const double *mass, *lever, *Icom; /* body k: mass [kg], com [m] and inertia about it [kg m^2], joint frame */
    const double *armature, *gravity;  /* n [kg m^2]; gravity acceleration in the world [m/s^2] */
    const double *q, *dq;
    double *R, *o, *z, *S; /* out: joint frames (n x 9, n x 3), world axes (n x 3), motion subspaces (n x 6) */
    double *g, *M, *h;     /* out: g (n), M (n x n), h (n) */
    double *work;          /* 18 n doubles */
    double *V, *Ab;        /* out if not NULL (dynamics only): body twists and, with ddq = 0 and no
                              gravity, spatial accelerations (n x 6, world axes, at the origin) */
} gproj_model_args;

int gproj_model(const gproj_model_args *a) {
    const int n = a->n;
    if (n <= 0) return -1;
    double Rw[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1}, ow[3] = {0, 0, 0};
    double *com = a->work;      /* n x 3: centre of mass in the world */
    double *Io = a->work + 3 * n; /* n x 9: rotational inertia about the world origin */
    double *Fb = a->work + 12 * n; /* n x 6: body forces (RNEA) */
    for (int k = 0; k < n; ++k) {
        double Rpl[9], tmp[3], Rj[9];
        const double *Rp = a->Rp + 9 * k, *pp = a->pp + 3 * k, *u = a->axis + 3 * k;
        double *R = a->R + 9 * k, *o = a->o + 3 * k, *z = a->z + 3 * k, *S = a->S + 6 * k;
        m3mul(Rw, Rp, Rpl);
        m3vec(Rw, pp, tmp);
        for (int i = 0; i < 3; ++i) o[i] = ow[i] + tmp[i];
        m3vec(Rpl, u, z);
        if (a->jtype[k] == 0) {
            axis_rotation(u, a->q[k], Rj);
            m3mul(Rpl, Rj, R);
            S[0] = z[0], S[1] = z[1], S[2] = z[2];
            cross3(o, z, S + 3); /* velocity of the body point at the world origin */
        } else {
            memcpy(R, Rpl, sizeof Rpl);
            for (int i = 0; i < 3; ++i) o[i] += z[i] * a->q[k];
            S[0] = S[1] = S[2] = 0.0;
            S[3] = z[0], S[4] = z[1], S[5] = z[2];
        }
        memcpy(Rw, R, sizeof Rw);
        memcpy(ow, o, sizeof ow);
        /* body k in the world: com c, inertia about the origin Io = R Ic R^T + m (|c|^2 I - c c^T) */
        double *c = com + 3 * k;
        m3vec(R, a->lever + 3 * k, tmp);
        for (int i = 0; i < 3; ++i) c[i] = o[i] + tmp[i];
        if (a->dynamics) {
            double RI[9], Rt[9], *I = Io + 9 * k;
            const double m = a->mass[k], cc = dot3(c, c);
            for (int r = 0; r < 3; ++r)
                for (int s = 0; s < 3; ++s) Rt[3 * r + s] = R[3 * s + r];
            m3mul(R, a->Icom + 9 * k, RI);
            m3mul(RI, Rt, I);
            for (int r = 0; r < 3; ++r)
                for (int s = 0; s < 3; ++s) I[3 * r + s] += m * ((r == s ? cc : 0.0) - c[r] * c[s]);
        }
    }
    /* g: tau_j = -z_j . ((sum_k>=j m_k c_k - m_j+ o_j) x gravity)  (revolute), -z_j . (m_j+ gravity) */
    {
        double msum = 0.0, hsum[3] = {0, 0, 0};
        for (int k = n - 1; k >= 0; --k) {
            const double m = a->mass[k], *c = com + 3 * k, *o = a->o + 3 * k, *z = a->z + 3 * k;
            msum += m;
            for (int i = 0; i < 3; ++i) hsum[i] += m * c[i];
            if (a->jtype[k] == 0) {
                double r[3], f[3];
                for (int i = 0; i < 3; ++i) r[i] = hsum[i] - msum * o[i];
                cross3(r, a->gravity, f);
                a->g[k] = -dot3(z, f);
            } else {
                a->g[k] = -msum * dot3(z, a->gravity);
            }
        }
    }
    if (!a->dynamics) return 0;
    /* M by composite rigid bodies: M[i][j] = S_i . (Ic_j S_j), i <= j, Ic_j = sum_k>=j I_k */
    {
        double mc = 0.0, hc[3] = {0, 0, 0}, Ic[9] = {0, 0, 0, 0, 0, 0, 0, 0, 0};
        for (int j = n - 1; j >= 0; --j) {
            const double m = a->mass[j], *c = com + 3 * j;
            mc += m;
            for (int i = 0; i < 3; ++i) hc[i] += m * c[i];
            for (int i = 0; i < 9; ++i) Ic[i] += Io[9 * j + i];
            const double *S = a->S + 6 * j;
            double K[3], L[3], t[3];
            /* momentum of the composite body moving with S: K = Ic w + hc x v, L = mc v - hc x w */
            m3vec(Ic, S, K);
            cross3(hc, S + 3, t);
            for (int i = 0; i < 3; ++i) K[i] += t[i];
            cross3(hc, S, t);
            for (int i = 0; i < 3; ++i) L[i] = mc * S[3 + i] - t[i];
            for (int i = 0; i <= j; ++i) {
                const double *Si = a->S + 6 * i;
                double v = dot3(Si, K) + dot3(Si + 3, L);
                a->M[(size_t)i * n + j] = v;
                a->M[(size_t)j * n + i] = v;
            }
            a->M[(size_t)j * n + j] += a->armature[j];
        }
    }
    /* h by recursive Newton-Euler with ddq = 0, the base accelerating at -gravity */
    {
        double V[6] = {0, 0, 0, 0, 0, 0}, A[6] = {0, 0, 0, -a->gravity[0], -a->gravity[1], -a->gravity[2]};
        double Ab[6] = {0, 0, 0, 0, 0, 0}; /* the same without gravity: the drift of the frames */
        for (int k = 0; k < n; ++k) {
            const double *S = a->S + 6 * k, qd = a->dq[k], m = a->mass[k], *c = com + 3 * k, *I = Io + 9 * k;
            for (int i = 0; i < 6; ++i) V[i] += S[i] * qd;
            /* A += (V x S) qd: (w x Sw, w x Sv + v x Sw); the same increment for Ab */
            double t1[3], t2[3], dA[6];
            cross3(V, S, t1);
            for (int i = 0; i < 3; ++i) dA[i] = t1[i] * qd;
            cross3(V, S + 3, t1);
            cross3(V + 3, S, t2);
            for (int i = 0; i < 3; ++i) dA[3 + i] = (t1[i] + t2[i]) * qd;
            for (int i = 0; i < 6; ++i) A[i] += dA[i];
            if (a->V) {
                for (int i = 0; i < 6; ++i) Ab[i] += dA[i];
                memcpy(a->V + 6 * k, V, sizeof V);
                memcpy(a->Ab + 6 * k, Ab, sizeof Ab);
            }
            /* F = I A + V x* (I V), with I (w, v) = (Io w + h x v, m v - h x w), h = m c */
            double hcm[3] = {m * c[0], m * c[1], m * c[2]}, KA[3], LA[3], KV[3], LV[3];
            m3vec(I, A, KA);
            cross3(hcm, A + 3, t1);
            for (int i = 0; i < 3; ++i) KA[i] += t1[i];
            cross3(hcm, A, t1);
            for (int i = 0; i < 3; ++i) LA[i] = m * A[3 + i] - t1[i];
            m3vec(I, V, KV);
            cross3(hcm, V + 3, t1);
            for (int i = 0; i < 3; ++i) KV[i] += t1[i];
            cross3(hcm, V, t1);
            for (int i = 0; i < 3; ++i) LV[i] = m * V[3 + i] - t1[i];
            /* (w, v) x* (K, L) = (w x K + v x L, w x L) */
            double *F = Fb + 6 * k;
            cross3(V, KV, t1);
            cross3(V + 3, LV, t2);
            for (int i = 0; i < 3; ++i) F[i] = KA[i] + t1[i] + t2[i];
            cross3(V, LV, t1);
            for (int i = 0; i < 3; ++i) F[3 + i] = LA[i] + t1[i];
        }
        double Fc[6] = {0, 0, 0, 0, 0, 0};
        for (int k = n - 1; k >= 0; --k) {
            for (int i = 0; i < 6; ++i) Fc[i] += Fb[6 * k + i];
            const double *S = a->S + 6 * k;
            a->h[k] = dot3(S, Fc) + dot3(S + 3, Fc + 3);
        }
    }
    return 0;
}

/* ------------------------------------------------------------------------- tasks */
/* row r of a PD law: s1 = (Kp e)_r, s2 = (Kd de)_r, gains d x d row-major */
static void pd_row(const double *Kp, const double *Kd, const double *e, const double *de, int d, int r, double *s1,
                   double *s2) {
    double p = 0.0, q = 0.0;
    for (int c = 0; c < d; ++c) {
        p += Kp[r * d + c] * e[c];
        q += Kd[r * d + c] * de[c];
    }
    *s1 = p;
    *s2 = q;
}

/* w = log(R) in R^3 (rotation vector, |w| <= pi) of a rotation matrix R: the angle from
 * the trace, the axis from the antisymmetric part; near pi (where sin -> 0) from the
 * diagonal, R_ii = cos(th) + (1 - cos(th)) u_i^2, with the signs of the antisymmetric part. */
static void so3_log(const double *R, double *w) {
    const double pi = 3.14159265358979323846;
    double tr = R[0] + R[4] + R[8];
    double th;
    if (tr >= 3.0) {
        tr = 3.0;
        th = 0.0;
    } else if (tr <= -1.0) {
        tr = -1.0;
        th = pi;
    } else {
        th = acos(0.5 * (tr - 1.0));
    }
    const double ax[3] = {R[7] - R[5], R[2] - R[6], R[3] - R[1]}; /* 2 sin(th) u */
    if (th >= pi - 1e-2) {
        const double c = 0.5 * (tr - 1.0), k = th * th / (1.0 - c);
        for (int i = 0; i < 3; ++i) {
            const double u2 = (R[4 * i] - c) * k; /* th^2 u_i^2 */
            w[i] = (ax[i] > 0.0 ? 1.0 : -1.0) * (u2 > 0.0 ? sqrt(u2) : 0.0);
        }
    } else {
        /* th / (2 sin th), with its series below 1e-4 rad */
        const double h = th > 1e-4 ? 0.5 * th / sin(th) : 0.5 * (1.0 + th * th / 6.0);
        for (int i = 0; i < 3; ++i) w[i] = h * ax[i];
    }
}

typedef struct {
    int ntask, m, n;
    const int *ttype;     /* 0 joint posture, 1 frame position, 2 frame with orientation rows */
    const int *row0;      /* ntask + 1: first row of each task in the stack */
    const int *sel_ptr;   /* ntask + 1 */
    const int *sel;       /* posture: joint indices; frame: rows of [position; orientation], 0..5 */
    const int *fjoint;    /* position: the frame's parent joint (0..n-1; -1: the world) */
    const double *fR, *fp; /* position: the frame's placement in that joint (ntask x 9, ntask x 3) */
    const int *tgt_ptr;   /* ntask + 1: the target block of each task */
    const double *target; /* posture: q_d, dq_d, ddq_d of the selected joints; frame: p_d, v_d, a_d, R_d (3 x 3 + 9) */
    const int *gain_ptr;  /* ntask + 1: offsets of dim x dim gain matrices */
    const double *kp, *kd, *ff; /* gains; feed-forward wrench (m) */
    const double *q, *dq;
    const double *R, *o, *z; /* the model's joint frames and world axes */
    const int *jtype;
    double *E, *dE, *J, *W; /* out: m, m, m x n, m */
    /* the dynamics formulation (accel != 0): a* = xdd_d + Kp^a e + Kd^a de, B = a* - dJ dq */
    const double *kpa, *kda, *V, *Ab; /* acceleration gains; the model's twists and drifts */
    double *A, *B;                    /* out: a* (m), B (m) */
    int accel;
} gproj_task_args;

int gproj_tasks(const gproj_task_args *a) {
    const int n = a->n;
    for (int t = 0; t < a->ntask; ++t) {
        const int r0 = a->row0[t], d = a->row0[t + 1] - r0, *sel = a->sel + a->sel_ptr[t];
        const double *tg = a->target + a->tgt_ptr[t];
        double *E = a->E + r0, *dE = a->dE + r0, *J = a->J + (size_t)r0 * n;
        memset(J, 0, sizeof(double) * (size_t)d * n);
        if (a->ttype[t] == 0) {
            for (int r = 0; r < d; ++r) {
                const int j = sel[r];
                E[r] = tg[r] - a->q[j];
                dE[r] = tg[d + r] - a->dq[j];
                J[(size_t)r * n + j] = 1.0;
            }
            if (a->accel) {
                for (int r = 0; r < d; ++r) a->B[r0 + r] = 0.0; /* the drift; a* is added below */
            }
        } else {
            /* a frame task: rows sel[r] of the 6-D [position; orientation] terms */
            const int f = a->fjoint[t];
            double p[3], Rf[9], J6[6 * 64], tmp[3], e6[6], de6[6];
            if (n > 64) return -3;
            if (f < 0) {
                memcpy(p, a->fp + 3 * t, sizeof p);
                memcpy(Rf, a->fR + 9 * t, sizeof Rf);
            } else {
                m3vec(a->R + 9 * f, a->fp + 3 * t, tmp);
                for (int i = 0; i < 3; ++i) p[i] = a->o[3 * f + i] + tmp[i];
                m3mul(a->R + 9 * f, a->fR + 9 * t, Rf);
            }
            for (int i = 0; i < 6 * n; ++i) J6[i] = 0.0;
            for (int j = 0; j <= f; ++j) {
                const double *zj = a->z + 3 * j;
                double col[3];
                if (a->jtype[j] == 0) {
                    double rr[3] = {p[0] - a->o[3 * j], p[1] - a->o[3 * j + 1], p[2] - a->o[3 * j + 2]};
                    cross3(zj, rr, col);
                    for (int i = 0; i < 3; ++i) J6[(3 + i) * n + j] = zj[i];
                } else {
                    col[0] = zj[0], col[1] = zj[1], col[2] = zj[2];
                }
                for (int i = 0; i < 3; ++i) J6[i * n + j] = col[i];
            }
            /* errors: p_d - p; log(R_d R^T) (world axes); rates: v_d - v, -w (the target rotation is fixed) */
            const int angular = a->ttype[t] == 2;
            for (int i = 0; i < 3; ++i) {
                e6[i] = tg[i] - p[i];
                de6[i] = tg[3 + i] - dot(J6 + i * n, a->dq, n);
                de6[3 + i] = angular ? -dot(J6 + (3 + i) * n, a->dq, n) : 0.0;
            }
            if (angular) {
                double Rt[9], Re[9];
                for (int r = 0; r < 3; ++r)
                    for (int c = 0; c < 3; ++c) Rt[3 * r + c] = Rf[3 * c + r];
                m3mul(tg + 9, Rt, Re);
                so3_log(Re, e6 + 3);
            } else {
                e6[3] = e6[4] = e6[5] = 0.0;
            }
            for (int r = 0; r < d; ++r) {
                const int ax = sel[r];
                memcpy(J + (size_t)r * n, J6 + ax * n, sizeof(double) * (size_t)n);
                E[r] = e6[ax];
                dE[r] = de6[ax];
            }
            if (a->accel) {
                /* the frame's classical acceleration at ddq = 0 (body f's twist (w, v_O), drift Ab):
                 * linear a_p = Ab_lin + Ab_ang x p + w x (v_O + w x p), angular Ab_ang */
                double a6[6] = {0, 0, 0, 0, 0, 0};
                if (f >= 0) {
                    const double *V = a->V + 6 * f, *Ab = a->Ab + 6 * f;
                    double t1[3], vp[3], t2[3];
                    cross3(V, p, t1);
                    for (int i = 0; i < 3; ++i) vp[i] = V[3 + i] + t1[i];
                    cross3(Ab, p, t1);
                    cross3(V, vp, t2);
                    for (int i = 0; i < 3; ++i) {
                        a6[i] = Ab[3 + i] + t1[i] + t2[i];
                        a6[3 + i] = Ab[i];
                    }
                }
                for (int r = 0; r < d; ++r) a->B[r0 + r] = a6[sel[r]];
            }
        }
        /* w = Kp e + Kd de + w_ff */
        const double *kp = a->kp + a->gain_ptr[t], *kd = a->kd + a->gain_ptr[t];
        for (int r = 0; r < d; ++r) {
            double s1, s2;
            pd_row(kp, kd, E, dE, d, r, &s1, &s2);
            a->W[r0 + r] = s1 + s2 + a->ff[r0 + r];
        }
        if (a->accel) {
            const double *kpa = a->kpa + a->gain_ptr[t], *kda = a->kda + a->gain_ptr[t];
            for (int r = 0; r < d; ++r) {
                double s1, s2;
                pd_row(kpa, kda, E, dE, d, r, &s1, &s2);
                /* the target's acceleration: posture block 2, frame block 2 (linear rows; 0 for angular) */
                const double ad = a->ttype[t] == 0 ? tg[2 * d + r] : (sel[r] < 3 ? tg[6 + sel[r]] : 0.0);
                const double astar = ad + s1 + s2;
                a->A[r0 + r] = astar;
                a->B[r0 + r] = astar - a->B[r0 + r];
            }
        }
    }
    return 0;
}

/* ------------------------------------------------------------------------- cycle */
typedef struct {
    const gproj_model_args *model;
    const gproj_task_args *tasks;
    const gproj_args *proj;               /* stack projectors (J, alpha, out = P) */
    const gproj_analytical_args *ana;     /* or NULL */
    const gproj_bounds_args *bounds;      /* or NULL */
    const gproj_wrench_args *wrench;      /* or NULL */
    const double *dtD, *damping;          /* QP: Mt = M + dtD (n x n), bias = h + damping * dq */
    const gproj_dynamics_args *dynamics;  /* or NULL */
} gproj_cycle_args;

static int all_finite(const double *x, const double *y, int n) { /* sum of squares finite (huge counts too) */
    double s = 0.0;
    for (int i = 0; i < n; ++i) s += x[i] * x[i] + (y ? y[i] * y[i] : 0.0);
    return isfinite(s);
}

/* Returns 0; 1 if q or dq is not finite (nothing computed); 2 if the torque is not finite
 * (a target, a gain...: the caller diagnoses); -1 if M~ is not positive definite (wrench);
 * other negatives on bad sizes. */
int gproj_cycle(const gproj_cycle_args *c) {
    if (!all_finite(c->model->q, c->model->dq, c->model->n)) return 1;
    int code = gproj_model(c->model);
    if (code != 0) return code;
    code = gproj_tasks(c->tasks);
    if (code != 0) return code;
    code = gproj_stack_projectors_s(c->proj);
    if (code != 0) return code - 10;
    if (c->ana) {
        code = gproj_analytical_torque_s(c->ana);
        if (code != 0) return code;
        return all_finite(c->ana->tau, NULL, c->ana->n) ? 0 : 2;
    }
    if (c->wrench || c->dynamics) {
        const gproj_model_args *m = c->model;
        const int n = m->n;
        double *Mt = (double *)(c->wrench ? c->wrench->Mt : c->dynamics->Mt);
        double *bias = (double *)(c->wrench ? c->wrench->bias : c->dynamics->bias);
        for (int i = 0; i < n * n; ++i) Mt[i] = m->M[i] + c->dtD[i];
        for (int i = 0; i < n; ++i) bias[i] = c->damping[i] * m->dq[i] + m->h[i];
        if (c->bounds) gproj_joint_bounds(c->bounds);
        code = c->wrench ? gproj_wrench_qp(c->wrench) : gproj_dynamics_qp(c->dynamics);
        if (code != 0) return code;
        return all_finite(c->wrench ? c->wrench->tau0 : c->dynamics->tau0, NULL, n) ? 0 : 2;
    }
    return 0;
}
