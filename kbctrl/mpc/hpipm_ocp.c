/* HPIPM's OCP QP interior point, driven from kbctrl.mpc.qp with two calls per sample.
 *
 * kbctrl compiles this file once (gcc, against the HPIPM and BLASFEO that ship in the
 * casadi wheel) and caches the library beside its other compiled code. The QP is
 *
 *   min  sum_k 0.5 [u;x]' [R S; S' Q] [u;x] + r'u + q'x
 *   s.t. x_{k+1} = A_k x_k + B_k u_k + b_k,  x_0 = x0 (given at solve time),
 *        lbu <= u_k[idxbu] <= ubu,  lg <= C_k x_k + D_k u_k <= ug,
 *
 * with stage k's data packed in one buffer, in this order and column-major (kb_pack gathers it
 * from the QP's nonzeros through the map that kb_set_map keeps; kb_load hands it to HPIPM):
 * A (nx[k+1] x nx[k]), B (nx[k+1] x nu[k]), b, Q (nx x nx, full), S (nu x nx), R (nu x nu),
 * q, r, lbu, ubu, lbu mask, ubu mask, C (ng x nx), D (ng x nu), lg, ug, lg mask, ug mask;
 * at stage N only Q, q, C, lg, ug and their masks. A mask entry 0 drops that side.
 *
 * x_0 is not a variable: kb_solve folds it into stage 0 (b_0 + A_0 x0, r_0 + S_0 x0,
 * the general rows' bounds minus C_0 x0), so HPIPM's stage 0 has no states. That is
 * the whole feedback phase: three small products and the interior point.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "blasfeo_d_aux.h"
#include "hpipm_d_ocp_qp.h"
#include "hpipm_d_ocp_qp_dim.h"
#include "hpipm_d_ocp_qp_ipm.h"
#include "hpipm_d_ocp_qp_seed.h"
#include "hpipm_d_ocp_qp_sol.h"

typedef struct {
    int n_idx, n_div, n_mask, n_src;  /* the gather map of kb_pack (kb_set_map) */
    int *idx, *div_at, *div_by, *mask_at, *mask_of;
    double *sgn, *src;
} kb_map;

typedef struct {
    int N;
    int *nx, *nu, *nbu, *ng;          /* the caller's dimensions (nx[0] the eliminated state) */
    int *hnx, *hnbx, *hns;            /* HPIPM's: hnx[0] = 0, no state bounds, no soft constraints */
    int **idxbu;
    double *data;                     /* the packed stage data (kb_load) */
    int *offset;                      /* where stage k starts in data */
    double *b0, *r0, *lg0, *ug0;      /* stage 0's vectors with x0 folded in */
    struct d_ocp_qp_dim dim;
    struct d_ocp_qp qp;
    struct d_ocp_qp_sol sol;
    struct d_ocp_qp_ipm_arg arg;
    struct d_ocp_qp_ipm_ws ws;
    void *mem_dim, *mem_qp, *mem_sol, *mem_arg, *mem_ws;
    /* The solution's sensitivities to x0 (kb_sensitivities; allocated by kb_enable_sensitivities). */
    int sens;
    struct d_ocp_qp_seed seed;
    struct d_ocp_qp_sol dsol;
    void *mem_seed, *mem_dsol;
    double *db0, *dr0, *dlg0, *dug0;
    kb_map map;
    /* Hot start (kb_set_hot): the next solve starts from the last solution's multipliers and slacks. */
    int hot, have_sol, hot_iter_max;
} kb_hpipm;

static int stage_size(const kb_hpipm *h, int k) {
    int nx = h->nx[k], nu = k < h->N ? h->nu[k] : 0, ng = h->ng[k], nbu = k < h->N ? h->nbu[k] : 0;
    int size = nx * nx + nx + ng * nx + 4 * ng;   /* Q, q, C, lg, ug, masks */
    if (k < h->N) {
        int nx1 = h->nx[k + 1];
        size += nx1 * nx + nx1 * nu + nx1 + nu * nx + nu * nu + nu + 4 * nbu + ng * nu;
    }
    return size;
}

int kb_data_size(kb_hpipm *h) { return h->offset[h->N + 1]; }

kb_hpipm *kb_new(int N, const int *nx, const int *nu, const int *nbu, const int *ng, const int *idxbu,
                 int mode, int iter_max, double tol) {
    kb_hpipm *h = calloc(1, sizeof(kb_hpipm));
    h->N = N;
    h->nx = calloc(N + 1, sizeof(int));
    h->nu = calloc(N + 1, sizeof(int));
    h->nbu = calloc(N + 1, sizeof(int));
    h->ng = calloc(N + 1, sizeof(int));
    h->hnx = calloc(N + 1, sizeof(int));
    h->hnbx = calloc(N + 1, sizeof(int));
    h->hns = calloc(N + 1, sizeof(int));
    h->idxbu = calloc(N + 1, sizeof(int *));
    int pos = 0;
    for (int k = 0; k <= N; k++) {
        h->nx[k] = nx[k];
        h->nu[k] = k < N ? nu[k] : 0;
        h->nbu[k] = k < N ? nbu[k] : 0;
        h->ng[k] = ng[k];
        h->hnx[k] = k == 0 ? 0 : nx[k];
        h->idxbu[k] = calloc(h->nbu[k] + 1, sizeof(int));
        for (int i = 0; i < h->nbu[k]; i++) h->idxbu[k][i] = idxbu[pos++];
    }
    h->offset = calloc(N + 2, sizeof(int));
    for (int k = 0; k <= N; k++) h->offset[k + 1] = h->offset[k] + stage_size(h, k);
    h->data = calloc(h->offset[N + 1] + 1, sizeof(double));
    h->b0 = calloc(nx[1] + 1, sizeof(double));
    h->r0 = calloc(h->nu[0] + 1, sizeof(double));
    h->lg0 = calloc(ng[0] + 1, sizeof(double));
    h->ug0 = calloc(ng[0] + 1, sizeof(double));

    h->mem_dim = malloc(d_ocp_qp_dim_memsize(N));
    d_ocp_qp_dim_create(N, &h->dim, h->mem_dim);
    d_ocp_qp_dim_set_all(h->hnx, h->nu, h->hnbx, h->nbu, h->ng, h->hns, &h->dim);
    h->mem_qp = malloc(d_ocp_qp_memsize(&h->dim));
    d_ocp_qp_create(&h->dim, &h->qp, h->mem_qp);
    h->mem_sol = malloc(d_ocp_qp_sol_memsize(&h->dim));
    d_ocp_qp_sol_create(&h->dim, &h->sol, h->mem_sol);
    h->mem_arg = malloc(d_ocp_qp_ipm_arg_memsize(&h->dim));
    d_ocp_qp_ipm_arg_create(&h->dim, &h->arg, h->mem_arg);
    d_ocp_qp_ipm_arg_set_default((enum hpipm_mode) mode, &h->arg);
    d_ocp_qp_ipm_arg_set_iter_max(&iter_max, &h->arg);
    d_ocp_qp_ipm_arg_set_tol_stat(&tol, &h->arg);
    d_ocp_qp_ipm_arg_set_tol_eq(&tol, &h->arg);
    d_ocp_qp_ipm_arg_set_tol_ineq(&tol, &h->arg);
    d_ocp_qp_ipm_arg_set_tol_comp(&tol, &h->arg);
    if (mode == SPEED_ABS) {
        /* The absolute form stops on complementarity alone and skips every residual; ask for
         * the residuals once, at the exit, so that the caller can judge the solution. */
        int one = 1;
        d_ocp_qp_ipm_arg_set_comp_dual_sol_eq(&one, &h->arg);
        d_ocp_qp_ipm_arg_set_comp_res_exit(&one, &h->arg);
    }
    h->mem_ws = malloc(d_ocp_qp_ipm_ws_memsize(&h->dim, &h->arg));
    d_ocp_qp_ipm_ws_create(&h->dim, &h->arg, &h->ws, h->mem_ws);
    for (int k = 0; k < N; k++)
        if (h->nbu[k]) d_ocp_qp_set_idxbu(k, h->idxbu[k], &h->qp);
    return h;
}

void kb_free(kb_hpipm *h) {
    if (!h) return;
    for (int k = 0; k <= h->N; k++) free(h->idxbu[k]);
    free(h->idxbu);
    free(h->nx); free(h->nu); free(h->nbu); free(h->ng); free(h->hnx); free(h->hnbx); free(h->hns);
    free(h->offset); free(h->data); free(h->b0); free(h->r0); free(h->lg0); free(h->ug0);
    free(h->mem_dim); free(h->mem_qp); free(h->mem_sol); free(h->mem_arg); free(h->mem_ws);
    free(h->mem_seed); free(h->mem_dsol); free(h->db0); free(h->dr0); free(h->dlg0); free(h->dug0);
    free(h->map.idx); free(h->map.div_at); free(h->map.div_by); free(h->map.mask_at); free(h->map.mask_of);
    free(h->map.sgn); free(h->map.src);
    free(h);
}

/* Pointers to stage k's blocks in the packed buffer. */
typedef struct { double *A, *B, *b, *Q, *S, *R, *q, *r, *lbu, *ubu, *lbu_m, *ubu_m, *C, *D, *lg, *ug, *lg_m, *ug_m; } blocks;

static blocks stage_blocks(const kb_hpipm *h, int k) {
    blocks s;
    memset(&s, 0, sizeof(s));
    double *p = h->data + h->offset[k];
    int nx = h->nx[k], nu = k < h->N ? h->nu[k] : 0, ng = h->ng[k], nbu = k < h->N ? h->nbu[k] : 0;
    int nx1 = k < h->N ? h->nx[k + 1] : 0;
    if (k < h->N) { s.A = p; p += nx1 * nx; s.B = p; p += nx1 * nu; s.b = p; p += nx1; }
    s.Q = p; p += nx * nx;
    if (k < h->N) { s.S = p; p += nu * nx; s.R = p; p += nu * nu; }
    s.q = p; p += nx;
    if (k < h->N) { s.r = p; p += nu; s.lbu = p; p += nbu; s.ubu = p; p += nbu; s.lbu_m = p; p += nbu;
                    s.ubu_m = p; p += nbu; }
    s.C = p; p += ng * nx;
    if (k < h->N) { s.D = p; p += ng * nu; }
    s.lg = p; p += ng; s.ug = p; p += ng; s.lg_m = p; p += ng; s.ug_m = p;
    return s;
}

double *kb_data(kb_hpipm *h) { return h->data; }

/* Hand the packed buffer (already written through kb_data) to HPIPM: the preparation phase. */
void kb_load(kb_hpipm *h) {
    for (int k = 0; k <= h->N; k++) {
        blocks s = stage_blocks(h, k);
        if (k < h->N) {
            d_ocp_qp_set_B(k, s.B, &h->qp);
            d_ocp_qp_set_R(k, s.R, &h->qp);
            if (h->nbu[k]) {
                d_ocp_qp_set_lbu(k, s.lbu, &h->qp);
                d_ocp_qp_set_ubu(k, s.ubu, &h->qp);
                d_ocp_qp_set_lbu_mask(k, s.lbu_m, &h->qp);
                d_ocp_qp_set_ubu_mask(k, s.ubu_m, &h->qp);
            }
            if (h->ng[k]) d_ocp_qp_set_D(k, s.D, &h->qp);
        }
        if (k > 0) {
            if (k < h->N) {
                d_ocp_qp_set_A(k, s.A, &h->qp);
                d_ocp_qp_set_b(k, s.b, &h->qp);
                d_ocp_qp_set_S(k, s.S, &h->qp);
                d_ocp_qp_set_r(k, s.r, &h->qp);
            }
            d_ocp_qp_set_Q(k, s.Q, &h->qp);
            d_ocp_qp_set_q(k, s.q, &h->qp);
            if (h->ng[k]) {
                d_ocp_qp_set_C(k, s.C, &h->qp);
                d_ocp_qp_set_lg(k, s.lg, &h->qp);
                d_ocp_qp_set_ug(k, s.ug, &h->qp);
            }
        }
        if (h->ng[k]) {
            d_ocp_qp_set_lg_mask(k, s.lg_m, &h->qp);
            d_ocp_qp_set_ug_mask(k, s.ug_m, &h->qp);
        }
    }
}

static int *copy_ints(const int *v, int n) {
    int *out = malloc((n + 1) * sizeof(int));
    memcpy(out, v, n * sizeof(int));
    return out;
}

/* The gather map from the QP's nonzeros to the packed buffer, set once (kbctrl.mpc.qp builds it).
 * The source vector is [P's nonzeros (nP), A's (nA), q (n), l (m), u (m), 0, 1]; buffer entry i is
 * src[idx[i]] * sgn[i], then divided by src[div_by[j]] at div_at[j]; a bound at mask_of[j] of at
 * least BIG in magnitude is no bound: it becomes 0 and its mask entry mask_at[j] 0 (else 1). */
int kb_set_map(kb_hpipm *h, int n_src, int n_idx, const int *idx, const double *sgn, int n_div,
               const int *div_at, const int *div_by, int n_mask, const int *mask_at, const int *mask_of) {
    if (n_idx != kb_data_size(h)) return -1;
    kb_map *m = &h->map;
    free(m->idx); free(m->div_at); free(m->div_by); free(m->mask_at); free(m->mask_of); free(m->sgn); free(m->src);
    m->n_src = n_src; m->n_idx = n_idx; m->n_div = n_div; m->n_mask = n_mask;
    m->idx = copy_ints(idx, n_idx);
    m->div_at = copy_ints(div_at, n_div);
    m->div_by = copy_ints(div_by, n_div);
    m->mask_at = copy_ints(mask_at, n_mask);
    m->mask_of = copy_ints(mask_of, n_mask);
    m->sgn = malloc((n_idx + 1) * sizeof(double));
    memcpy(m->sgn, sgn, n_idx * sizeof(double));
    m->src = calloc(n_src + 1, sizeof(double));
    return 0;
}

/* The preparation's packing: the QP's data through the map into the buffer, then kb_load.
 * Bounds are clipped to +-big first (a NaN stays NaN, as the solve then reports). */
int kb_pack(kb_hpipm *h, const double *P, int nP, const double *A, int nA, const double *q, int n,
            const double *l, const double *u, int m, double big) {
    kb_map *mp = &h->map;
    if (!mp->idx || nP + nA + n + 2 * m + 2 != mp->n_src) return -1;
    double *src = mp->src, *p = src;
    memcpy(p, P, nP * sizeof(double)); p += nP;
    memcpy(p, A, nA * sizeof(double)); p += nA;
    memcpy(p, q, n * sizeof(double)); p += n;
    for (int i = 0; i < m; i++) { double v = l[i]; p[i] = v > big ? big : (v < -big ? -big : v); }
    p += m;
    for (int i = 0; i < m; i++) { double v = u[i]; p[i] = v > big ? big : (v < -big ? -big : v); }
    p += m;
    p[0] = 0.0;
    p[1] = 1.0;
    double *buf = h->data;
    for (int i = 0; i < mp->n_idx; i++) buf[i] = src[mp->idx[i]] * mp->sgn[i];
    for (int j = 0; j < mp->n_div; j++) buf[mp->div_at[j]] /= src[mp->div_by[j]];
    for (int j = 0; j < mp->n_mask; j++) {
        double b = buf[mp->mask_of[j]];
        int keep = fabs(b) < big;
        buf[mp->mask_at[j]] = keep;
        buf[mp->mask_of[j]] = keep ? b : 0.0;
    }
    kb_load(h);
    return 0;
}

/* Hot start on (hot != 0) or off. With it, a solve after a successful one starts from that
 * solution's equality multipliers, inequality multipliers and slacks (each clipped from below at
 * min_value, HPIPM's lam0_min and t0_min) and from a zero step: the QP is in the step from its
 * linearisation point, which the caller has moved to (or shifted from) the last solution. Only a
 * mode that checks its residuals (speed, balance, robust) may hot start: the absolute form stops
 * on complementarity alone, which the last solution already meets. A hot solve that fails (or
 * takes more than iter_max iterations, at most the cold solve's) is retried at once from HPIPM's
 * cold start. */
void kb_set_hot(kb_hpipm *h, int hot, double min_value, int iter_max) {
    h->hot = hot;
    h->hot_iter_max = iter_max < h->arg.iter_max ? iter_max : h->arg.iter_max;
    h->arg.lam0_min = min_value;
    h->arg.t0_min = min_value;
}

/* The tolerance on every residual from the next solve on (the advanced-step preparation's
 * intermediate QPs take a looser one than the feedback's). */
void kb_set_tol(kb_hpipm *h, double tol) {
    d_ocp_qp_ipm_arg_set_tol_stat(&tol, &h->arg);
    d_ocp_qp_ipm_arg_set_tol_eq(&tol, &h->arg);
    d_ocp_qp_ipm_arg_set_tol_ineq(&tol, &h->arg);
    d_ocp_qp_ipm_arg_set_tol_comp(&tol, &h->arg);
}

/* Shift the last solution's multipliers and slacks one stage earlier (stage k takes stage k+1's,
 * where their sizes agree; the last stages keep theirs), as the caller shifts its plan by one
 * sample: the next hot start then begins from the multipliers of the stages it continues. */
void kb_shift_duals(kb_hpipm *h) {
    if (!h->have_sol) return;
    for (int k = 0; k + 1 < h->N; k++) {
        int m0 = 2 * (h->nbu[k] + h->hnbx[k] + h->ng[k]), m1 = 2 * (h->nbu[k + 1] + h->hnbx[k + 1] + h->ng[k + 1]);
        if (m0 == m1 && m0 > 0) {
            blasfeo_dveccp(m0, &h->sol.lam[k + 1], 0, &h->sol.lam[k], 0);
            blasfeo_dveccp(m0, &h->sol.t[k + 1], 0, &h->sol.t[k], 0);
        }
        if (h->nx[k + 1] == h->nx[k + 2]) blasfeo_dveccp(h->nx[k + 1], &h->sol.pi[k + 1], 0, &h->sol.pi[k], 0);
    }
}

static double *get_ux(const kb_hpipm *h, struct d_ocp_qp_sol *sol, double *p);

/* Forget the last solution: the next solve starts cold. */
void kb_forget(kb_hpipm *h) { h->have_sol = 0; }

static int solve_once(kb_hpipm *h, int *iter) {
    d_ocp_qp_ipm_solve(&h->qp, &h->sol, &h->arg, &h->ws);
    int status;
    d_ocp_qp_ipm_get_status(&h->ws, &status);
    d_ocp_qp_ipm_get_iter(&h->ws, iter);
    return status;
}

/* The feedback phase: fold x0 into stage 0 and solve. ux receives u_0, x_1, u_1, ..., u_{N-1}, x_N.
 * Returns HPIPM's status (0 success, 1 max iterations, 2 minimum step, 3 NaN); iter (both attempts'
 * iterations where a hot start fell back to a cold one), res (the largest of the stationarity,
 * equality, inequality and complementarity residuals) and hot_used (0: a cold start, 1: a hot one,
 * 2: a hot one that failed and was retried cold) out. */
int kb_solve(kb_hpipm *h, const double *x0, double *ux, int *iter, double *res, int *hot_used) {
    blocks s = stage_blocks(h, 0);
    int nx = h->nx[0], nx1 = h->nx[1], nu = h->nu[0], ng = h->ng[0];
    for (int i = 0; i < nx1; i++) {
        double v = s.b[i];
        for (int j = 0; j < nx; j++) v += s.A[i + j * nx1] * x0[j];
        h->b0[i] = v;
    }
    for (int i = 0; i < nu; i++) {
        double v = s.r[i];
        for (int j = 0; j < nx; j++) v += s.S[i + j * nu] * x0[j];
        h->r0[i] = v;
    }
    for (int i = 0; i < ng; i++) {
        double v = 0.0;
        for (int j = 0; j < nx; j++) v += s.C[i + j * ng] * x0[j];
        h->lg0[i] = s.lg[i] - v;
        h->ug0[i] = s.ug[i] - v;
    }
    d_ocp_qp_set_b(0, h->b0, &h->qp);
    d_ocp_qp_set_r(0, h->r0, &h->qp);
    if (ng) {
        d_ocp_qp_set_lg(0, h->lg0, &h->qp);
        d_ocp_qp_set_ug(0, h->ug0, &h->qp);
    }
    int status, hot_iter = 0;
    *hot_used = 0;
    if (h->hot && h->have_sol) {
        for (int k = 0; k <= h->N; k++) blasfeo_dvecse(h->nu[k] + h->hnx[k], 0.0, &h->sol.ux[k], 0);
        int cold_iter_max = h->arg.iter_max;
        h->arg.warm_start = 3;
        h->arg.iter_max = h->hot_iter_max;
        status = solve_once(h, &hot_iter);
        h->arg.warm_start = 0;
        h->arg.iter_max = cold_iter_max;
        *hot_used = status == 0 ? 1 : 2;
    }
    if (*hot_used != 1) {
        status = solve_once(h, iter);
        *iter += hot_iter;
    } else {
        *iter = hot_iter;
    }
    h->have_sol = status == 0;
    double r[4];
    d_ocp_qp_ipm_get_max_res_stat(&h->ws, &r[0]);
    d_ocp_qp_ipm_get_max_res_eq(&h->ws, &r[1]);
    d_ocp_qp_ipm_get_max_res_ineq(&h->ws, &r[2]);
    d_ocp_qp_ipm_get_max_res_comp(&h->ws, &r[3]);
    *res = r[0];
    for (int i = 1; i < 4; i++) if (r[i] > *res) *res = r[i];
    get_ux(h, &h->sol, ux);
    return status;
}

/* Ask the interior point for the factorisation at its exit, which kb_sensitivities reuses.
 * It costs one more factorisation per solve, so it is off until asked for; and it must be
 * asked for before the workspace sizes it: here the workspace is made anew. */
void kb_enable_sensitivities(kb_hpipm *h) {
    if (h->sens) return;
    int one = 1;
    d_ocp_qp_ipm_arg_set_update_fact_exit(&one, &h->arg);
    free(h->mem_ws);
    h->mem_ws = malloc(d_ocp_qp_ipm_ws_memsize(&h->dim, &h->arg));
    d_ocp_qp_ipm_ws_create(&h->dim, &h->arg, &h->ws, h->mem_ws);
    h->mem_seed = malloc(d_ocp_qp_seed_memsize(&h->dim));
    d_ocp_qp_seed_create(&h->dim, &h->seed, h->mem_seed);
    h->mem_dsol = malloc(d_ocp_qp_sol_memsize(&h->dim));
    d_ocp_qp_sol_create(&h->dim, &h->dsol, h->mem_dsol);
    h->db0 = calloc(h->nx[1] + 1, sizeof(double));
    h->dr0 = calloc(h->nu[0] + 1, sizeof(double));
    h->dlg0 = calloc(h->ng[0] + 1, sizeof(double));
    h->dug0 = calloc(h->ng[0] + 1, sizeof(double));
    h->sens = 1;
}

/* The inequality multipliers of a solution, stage by stage: lam_lbu, lam_ubu (nbu each), lam_lg,
 * lam_ug (ng each); kb_nlam is their count. */
int kb_nlam(kb_hpipm *h) {
    int n = 0;
    for (int k = 0; k <= h->N; k++) n += 2 * h->nbu[k] + 2 * h->ng[k];
    return n;
}

static double *get_lam(const kb_hpipm *h, struct d_ocp_qp_sol *sol, double *p) {
    for (int k = 0; k <= h->N; k++) {
        if (h->nbu[k]) {
            d_ocp_qp_sol_get_lam_lbu(k, sol, p); p += h->nbu[k];
            d_ocp_qp_sol_get_lam_ubu(k, sol, p); p += h->nbu[k];
        }
        if (h->ng[k]) {
            d_ocp_qp_sol_get_lam_lg(k, sol, p); p += h->ng[k];
            d_ocp_qp_sol_get_lam_ug(k, sol, p); p += h->ng[k];
        }
    }
    return p;
}

/* After kb_solve: the solution's inequality multipliers (kb_nlam of them). */
void kb_multipliers(kb_hpipm *h, double *lam) { get_lam(h, &h->sol, lam); }

/* One solve of the interior point's last KKT system for the change d of x0 (nx[0] entries) into
 * dsol: x0 enters stage 0 as b_0 + A_0 x0, r_0 + S_0 x0 and the general rows' bounds minus C_0 x0,
 * so the seed of d is A_0 d, S_0 d and -C_0 d at stage 0 (HPIPM's forward sensitivity). */
static void solve_seed(kb_hpipm *h, const double *d) {
    blocks s = stage_blocks(h, 0);
    int nx = h->nx[0], nx1 = h->nx[1], nu = h->nu[0], ng = h->ng[0];
    for (int i = 0; i < nx1; i++) {
        double v = 0.0;
        for (int j = 0; j < nx; j++) v += s.A[i + j * nx1] * d[j];
        h->db0[i] = v;
    }
    for (int i = 0; i < nu; i++) {
        double v = 0.0;
        for (int j = 0; j < nx; j++) v += s.S[i + j * nu] * d[j];
        h->dr0[i] = v;
    }
    for (int i = 0; i < ng; i++) {
        double v = 0.0;
        for (int j = 0; j < nx; j++) v += s.C[i + j * ng] * d[j];
        h->dlg0[i] = -v;
        h->dug0[i] = -v;
    }
    d_ocp_qp_seed_set_zero(&h->seed);
    d_ocp_qp_seed_set_seed_b(0, h->db0, &h->seed);
    d_ocp_qp_seed_set_seed_r(0, h->dr0, &h->seed);
    if (ng) {
        d_ocp_qp_seed_set_seed_lg(0, h->dlg0, &h->seed);
        d_ocp_qp_seed_set_seed_ug(0, h->dug0, &h->seed);
    }
    d_ocp_qp_ipm_sens_frw(&h->qp, &h->seed, &h->dsol, &h->arg, &h->ws);
}

/* dsol's primal part in kb_solve's order (u_0, x_1, ..., x_N); returns the end of what it wrote. */
static double *get_ux(const kb_hpipm *h, struct d_ocp_qp_sol *sol, double *p) {
    for (int k = 0; k <= h->N; k++) {
        if (k > 0) { d_ocp_qp_sol_get_x(k, sol, p); p += h->nx[k]; }
        if (k < h->N) { d_ocp_qp_sol_get_u(k, sol, p); p += h->nu[k]; }
    }
    return p;
}

/* After kb_solve: the derivative of the solution (kb_solve's order) with respect to each entry j of
 * x0, column-major into S (one column of the solution's length per entry), and where dlam is not
 * NULL that of the inequality multipliers (kb_multipliers' order, one column of kb_nlam per
 * entry): solve_seed of each unit direction. Returns 0, or -1 when sensitivities were not enabled. */
int kb_sensitivities(kb_hpipm *h, double *S, double *dlam) {
    if (!h->sens) return -1;
    int nx = h->nx[0];
    double *e = calloc(nx + 1, sizeof(double)), *p = S, *q = dlam;
    for (int j = 0; j < nx; j++) {
        e[j] = 1.0;
        solve_seed(h, e);
        e[j] = 0.0;
        p = get_ux(h, &h->dsol, p);
        if (q) q = get_lam(h, &h->dsol, q);
    }
    free(e);
    return 0;
}

/* The tangential predictor's feedback, after a successful kb_solve at x0_hat with sensitivities
 * enabled: for the change d of x0, solve_seed, whose solution is the change of the QP's solution
 * while its active set holds (the QP is linear-quadratic in x0); dux receives it, in kb_solve's
 * order. Returns 1 where the active set holds: every side of a row that has a bound keeps its
 * slack t + dt >= -tol (the barrier's tangent lets a side active at x0_hat move off its bound by
 * ~1e-5 of the change) and no side whose multiplier is above tol (an active one) is released
 * (lam + dlam < 0); 0 where it does not (dux is then not the QP's); -1 without sensitivities or a
 * solution. */
int kb_tangent(kb_hpipm *h, const double *d, double tol, double *dux) {
    if (!h->sens || !h->have_sol) return -1;
    solve_seed(h, d);
    for (int k = 0; k <= h->N; k++) {
        int nc = 2 * (h->nbu[k] + h->hnbx[k] + h->ng[k]);
        const double *t = h->sol.t[k].pa, *lam = h->sol.lam[k].pa;
        const double *dt = h->dsol.t[k].pa, *dlam = h->dsol.lam[k].pa, *mask = h->qp.d_mask[k].pa;
        for (int i = 0; i < nc; i++) {
            if (mask[i] == 0.0) continue;
            if (t[i] + dt[i] < -tol) return 0;
            if (lam[i] > tol && lam[i] + dlam[i] < 0.0) return 0;
        }
    }
    get_ux(h, &h->dsol, dux);
    return 1;
}
