/* The projection of positions onto a planned path's samples, in C: PlanGuidance's (tracking.py),
 * whose Python methods _project, _held and the stage-by-stage loop of _stage_refs are the reference
 * this follows test by test (tests/test_tracking.py compares the two at every sample of courses
 * with cusps). Built once with gcc (-ffp-contract=off, so that no product is fused and the
 * distances are Python's to the bit) and called through ctypes.
 *
 * The path: n samples, each with its point and unit tangent (xyt, row-major n x 4), its arc length
 * s and its leg; per leg, its last sample (leg_end), whether it ends at a cusp and the waypoint
 * that cusp is on (cusp_wp, -1 for none). */
#include <math.h>

typedef struct {
    const double *xyt;
    const double *s;
    const long long *leg;
    const long long *leg_end;
    const long long *cusp_end;
    const long long *cusp_wp;
    long long span;        /* samples in a projection's window */
    double sample_m;       /* the samples' spacing */
    double cusp_tol;       /* cusp_tolerance_m */
    double wp_cusp_tol;    /* at a cusp on a waypoint not reached yet (WAYPOINT_CUSP_TOL_M) */
} kb_path;

/* _cusp_tolerance: tol, at most wp_cusp_tol at a cusp on a waypoint not reached yet. */
static double cusp_tolerance(const kb_path *p, long long leg, double tol, long long active) {
    if (p->cusp_end[leg] && p->cusp_wp[leg] >= active && p->wp_cusp_tol < tol) tol = p->wp_cusp_tol;
    return tol;
}

/* How far (px, py) is short of sample j along its tangent (> 0: short of it). */
static double short_of(const kb_path *p, long long j, double px, double py) {
    const double *e = p->xyt + 4 * j;
    return (e[0] - px) * e[2] + (e[1] - py) * e[3];
}

/* _project: the nearest sample to (px, py) from j0 on, within its leg and the window (the first of
 * equal ones); *at_end: whether the point has come to the leg's cusp (then the cusp's sample). */
static long long project(const kb_path *p, double px, double py, long long j0, double tol,
                         long long active, int *at_end) {
    long long leg = p->leg[j0], j_end = p->leg_end[leg];
    long long j1 = j0 + p->span < j_end ? j0 + p->span : j_end;
    long long j = j0;
    double best = INFINITY;
    for (long long i = j0; i <= j1; i++) {
        double dx = p->xyt[4 * i] - px, dy = p->xyt[4 * i + 1] - py;
        double d = dx * dx + dy * dy;
        if (d < best) { best = d; j = i; }
    }
    *at_end = 0;
    tol = cusp_tolerance(p, leg, tol, active);
    if (p->cusp_end[leg] && p->s[j_end] - p->s[j] <= tol + p->sample_m && short_of(p, j_end, px, py) < tol) {
        j = j_end;
        *at_end = 1;
    }
    return j;
}

/* One point (the vessel's): out = (sample, at_end). */
void kb_project(const kb_path *p, double px, double py, long long j0, double tol, long long active,
                long long *out) {
    int at_end;
    out[0] = project(p, px, py, j0, tol, active, &at_end);
    out[1] = at_end;
}

/* The stage table's columns kb_stage_refs writes, in order (cols), and its per-call values (vals). */
enum { C_P0X, C_WX, C_WY, C_DIR, C_U_SCALE, C_W_CTE, C_LOOK, N_COLS };
enum { V_WX, V_WY, V_S_WP, V_FOCUS_M, V_FOCUS, V_LOOK_M, V_ZONE_M, N_VALS };

/* _stage_refs: the stages 1..n-1 of xy (row-major n x 2) projected from the vessel's sample j, each
 * from the last one's projection on (one past a cusp the last came to); hold_j >= 0: the held cusp
 * (cusp_hold), which a stage from hold_k - 1 on comes to within twice its tolerance short of it on
 * the leg that ends there (_held). crossed: the first cusp a stage came to and the stage after it,
 * or (-1, -1). Then each stage's row of out (row-major n x ncol, holding the template's values):
 * the sample's point and tangent (cols[C_P0X] on, four columns), the waypoint (vals[V_WX], V_WY),
 * the direction and speed scale of per_sample (n_samples x 4: direction, arc length, speed scale
 * cruising, approaching). With the active waypoint on the path at arc length vals[V_S_WP] (NAN:
 * none), a stage whose arc length is less than V_FOCUS_M from it has its cross-track weight times
 * V_FOCUS (where > 1) and the lookahead V_LOOK_M (where > 0), and one less than V_ZONE_M from it
 * (where >= 0) the approach speed. */
void kb_stage_refs(const kb_path *p, const double *xy, long long n, long long j, long long active,
                   long long hold_j, long long hold_k, long long *crossed, const double *per_sample,
                   const long long *cols, const double *vals, double *out, long long ncol) {
    crossed[0] = crossed[1] = -1;
    double s_wp = vals[V_S_WP];
    int focus = !isnan(s_wp);
    for (long long k = 0; k < n; k++) {
        int at_end = 0;
        if (k > 0) {
            double px = xy[2 * k], py = xy[2 * k + 1];
            j = project(p, px, py, j, p->cusp_tol, active, &at_end);
            if (!at_end && hold_j >= 0 && k >= hold_k - 1) {
                long long leg = p->leg[j];
                if (p->leg_end[leg] == hold_j
                    && short_of(p, hold_j, px, py) < 2.0 * cusp_tolerance(p, leg, p->cusp_tol, active)) {
                    j = hold_j;
                    at_end = 1;
                }
            }
        }
        double *row = out + k * ncol;
        const double *e = p->xyt + 4 * j, *ps = per_sample + 4 * j;
        for (int c = 0; c < 4; c++) row[cols[C_P0X] + c] = e[c];
        row[cols[C_WX]] = vals[V_WX];
        row[cols[C_WY]] = vals[V_WY];
        row[cols[C_DIR]] = ps[0];
        double u_scale = ps[2];
        if (focus) {
            double to_wp = fabs(ps[1] - s_wp);
            if (to_wp < vals[V_FOCUS_M]) {
                if (vals[V_FOCUS] > 1.0) row[cols[C_W_CTE]] *= vals[V_FOCUS];
                if (vals[V_LOOK_M] > 0.0) row[cols[C_LOOK]] = vals[V_LOOK_M];
            }
            if (vals[V_ZONE_M] >= 0.0 && to_wp < vals[V_ZONE_M]) u_scale = ps[3];
        }
        row[cols[C_U_SCALE]] = u_scale;
        if (at_end) {
            if (crossed[0] < 0) { crossed[0] = j; crossed[1] = k + 1; }
            j += 1;
        }
    }
}
