/* The LQR control law with ExactKappa: model/controller.py compile_law's generated code
 * (LqrController.actuation), satura, the cyclic's hold, the servo model and the integrals with
 * anti-windup, and LqrController.reset_on_ground -- line by line.
 *
 *   int hero_law_actuation(double *ls, const double *lc, const double *x, const double *ref,
 *                          const double *ff, int integrate);
 *       ls: LAW_COUNT state slots (law_layout.py), updated in place; the command is left in
 *           ls[LAW_CMD0..LAW_CMD4] (integers as doubles: the cyclic's hold compares with the
 *           last one), ls[LAW_SATURATED] says if it clamped;
 *       lc: LAWC_COUNT constants; x: the 11 states (STATE_NAMES order, e.g. a plant state
 *           array at PLANT_X); ref: the 11 reference values; ff: the 5 feedforward inputs;
 *       integrate: whether the integrals may grow this step. Returns 1 if an input was clamped.
 *   int hero_law_actuation_cs(double *ls, const double *lc, const double *x, const double *ref,
 *                             const double *ff, int integrate, double c, double s);
 *       the same with (s, c) = hero_sincos_steps(x[8]) given (the yaw's sine and cosine: the guidance
 *       needs the same two, so a step that runs both computes them once).
 *   void hero_law_reset_on_ground(double *ls, const double *lc, const double *command);
 *       the controller is off and `command` (5 inputs) goes to the servos (and is the last command).
 *   void hero_law_bench(double *ls, const double *lc, const double *x, const double *ref,
 *                       const double *ff, long n);
 *       n calls of hero_law_actuation with the same arguments (integrating).
 */
#include "physics.h"

/* a vector of masks (law_layout.py GM: a double's slot holding its bit pattern) */
static inline hero_md hero_md_load(const double *p) { hero_md v; __builtin_memcpy(&v, p, sizeof v); return v; }

/* term t of the four inputs' sums: acc[q] + ((gains * d[column]) & mask), lane by lane */
#define HERO_LAW_GROUP_TERM(t) case t: {                                                              \
        double dj = d[(long)lc[LAWC_GCOL0 + t]];                                                      \
        for (int q = 0; q < 4 / HERO_VN; q++) {                                                       \
            hero_vd k = hero_vd_load(lc + LAWC_GK0 + 4 * t + HERO_VN * q);                            \
            acc[q] = acc[q] + (hero_vd)((hero_md)(k * dj) & hero_md_load(lc + LAWC_GM0 + 4 * t + HERO_VN * q)); \
        }                                                                                             \
    } /* fall through */
/* term t of the fifth input's sum */
#define HERO_LAW_SOLO_TERM(t) case t: solo = solo + lc[LAWC_SK0 + t] * d[(long)lc[LAWC_SCOL0 + t]]; /* fall through */
/* the cases 0 .. HERO_LAW_MAX_STATES - 1 of a term, in order */
#define HERO_LAW_TERMS(T) T(0) T(1) T(2) T(3) T(4) T(5) T(6) T(7) T(8) T(9) \
                          T(10) T(11) T(12) T(13) T(14) T(15) T(16) T(17) T(18) T(19)
_Static_assert(HERO_LAW_MAX_STATES == 20, "HERO_LAW_TERMS lists a case for each slot of a sum's terms");

int hero_law_actuation_cs(double *ls, const double *lc, const double *x, const double *ref,
                          const double *ff, int integrate, double c, double s) {
    int n = (int)lc[LAWC_N];
    int lag = n > 11, integral = n > 16;
    double d[HERO_LAW_MAX_STATES];
    double ex = x[0] - ref[0];
    double ey = x[1] - ref[1];
    double n2 = ex * ex + ey * ey;
    if (n2 > lc[LAWC_MAX_POS2]) {
        double k = lc[LAWC_MAX_POS] / sqrt(n2);
        ex *= k; ey *= k;
    }
    double evx = x[3] - ref[3];
    double evy = x[4] - ref[4];
    n2 = evx * evx + evy * evy;
    if (n2 > lc[LAWC_MAX_VEL2]) {
        double k = lc[LAWC_MAX_VEL] / sqrt(n2);
        evx *= k; evy *= k;
    }
    double d8 = hero_remainder_turn(x[8] - ref[8]);  /* the yaw error the short way round */
    d[0] = c * ex + s * ey;
    d[1] = c * ey - s * ex;
    d[2] = x[2] - ref[2];
    d[3] = c * evx + s * evy;
    d[4] = c * evy - s * evx;
    d[5] = x[5] - ref[5];
    d[6] = x[6] - ref[6];
    d[7] = x[7] - ref[7];
    d[8] = d8;
    d[9] = x[9] - ref[9];
    d[10] = x[10] - ref[10];
    double *ua = ls + LAW_SERVO0;
    if (lag) {  /* inputs 0..3 HERO_VN at a time (element-wise: each lane its scalar difference), then 4 */
        for (int i = 0; i < 4; i += HERO_VN) hero_vd_store(d + 11 + i, hero_vd_load(ua + i) - hero_vd_load(ff + i));
        d[15] = ua[4] - ff[4];
    }
    double ix = 0.0, iy = 0.0, iz = 0.0, iyaw = 0.0;
    if (integral) {
        ix = ls[LAW_INT_X]; iy = ls[LAW_INT_Y]; iz = ls[LAW_INT_Z]; iyaw = ls[LAW_INT_YAW];
        d[16] = c * ix + s * iy;
        d[17] = c * iy - s * ix;
        d[18] = iz;
        d[19] = iyaw;
    }
    /* f - (t0 + t1 + ...) over the gains compile_law keeps, in column order (f - 0.0 if none): four
     * inputs' sums side by side over the columns any of them keeps (HERO_VN lanes to a vector: one
     * vector with AVX, two without), a left-out gain's term masked to +0.0, and the fifth input's alone
     * (law_layout.py). Each sum is one straight line of terms that the switch enters at its first
     * term (the terms fill the last slots of their arrays): no loop counter, and the masks are
     * stored, not recomputed */
    hero_vd acc[4 / HERO_VN] = {{0.0}};
    switch ((long)lc[LAWC_GFIRST]) {
        HERO_LAW_TERMS(HERO_LAW_GROUP_TERM)
        default: break;
    }
    double solo = 0.0;
    switch ((long)lc[LAWC_SFIRST]) {
        HERO_LAW_TERMS(HERO_LAW_SOLO_TERM)
        default: break;
    }
    /* the commands: u = f - sum clamped to the bounds (satura's order: below LO, else above HI) and
     * rounded half away from zero (hero_vd_round_half_away), the four side by side in lane order (lane
     * q: input GROUPq, its bounds GLO{q} / GHI{q}), then the fifth's; o and u in input order */
    long g[4] = {(long)lc[LAWC_GROUP0], (long)lc[LAWC_GROUP1], (long)lc[LAWC_GROUP2], (long)lc[LAWC_GROUP3]};
    double fg[4] = {ff[g[0]], ff[g[1]], ff[g[2]], ff[g[3]]};
    hero_vd ug[4 / HERO_VN], og[4 / HERO_VN];
    int clamped = 0;
    for (int q = 0; q < 4 / HERO_VN; q++) {
        hero_vd ui = hero_vd_load(fg + HERO_VN * q) - acc[q];
        hero_vd lo = hero_vd_load(lc + LAWC_GLO0 + HERO_VN * q), hi = hero_vd_load(lc + LAWC_GHI0 + HERO_VN * q);
        hero_md below = ui < lo, above = ui > hi;
        ui = hero_vd_select(below, lo, hero_vd_select(above, hi, ui));
        clamped |= hero_md_lanes(below | above);
        ug[q] = ui;
        og[q] = hero_vd_round_half_away(ui);
    }
    double o[5], u[5], hold = lc[LAWC_HOLD];
#pragma GCC unroll 4
    for (int q = 0; q < 4; q++) {
        u[g[q]] = ug[q / HERO_VN][q % HERO_VN];
        o[g[q]] = og[q / HERO_VN][q % HERO_VN];
    }
    {
        long i = (long)lc[LAWC_SOLO];
        double ui = ff[i] - solo;
        if (ui < lc[LAWC_LO0 + i]) { ui = lc[LAWC_LO0 + i]; clamped = 1; }
        else if (ui > lc[LAWC_HI0 + i]) { ui = lc[LAWC_HI0 + i]; clamped = 1; }
        u[i] = ui;
        o[i] = hero_round_half_away(ui);
    }
    if (hold > 0) {  /* the cyclic (inputs 1 and 2) holds its last command within HOLD */
        if (fabs(u[1] - ls[LAW_CMD0 + 1]) < hold) o[1] = ls[LAW_CMD0 + 1];
        if (fabs(u[2] - ls[LAW_CMD0 + 2]) < hold) o[2] = ls[LAW_CMD0 + 2];
    }
    if (lag) {
        double a = lc[LAWC_ALPHA];
        for (int i = 0; i < 4; i += HERO_VN) {
            hero_vd servo = hero_vd_load(ua + i);
            hero_vd_store(ua + i, servo + a * (hero_vd_load(o + i) - servo));
        }
        ua[4] += a * (o[4] - ua[4]);
    }
    if (integral && integrate && !clamped) {
        double T = lc[LAWC_T], lim = lc[LAWC_MAX_INT], ylim = lc[LAWC_MAX_INT_YAW];
        ix += T * ex;
        iy += T * ey;
        n2 = ix * ix + iy * iy;
        if (n2 > lc[LAWC_MAX_INT2]) {
            double k = lim / sqrt(n2);
            ix *= k; iy *= k;
        }
        iz += T * d[2];
        iyaw += T * d8;
        ls[LAW_INT_X] = ix;
        ls[LAW_INT_Y] = iy;
        ls[LAW_INT_Z] = iz > lim ? lim : iz < -lim ? -lim : iz;
        ls[LAW_INT_YAW] = iyaw > ylim ? ylim : iyaw < -ylim ? -ylim : iyaw;
    }
    for (int i = 0; i < 5; i++) ls[LAW_CMD0 + i] = o[i];
    ls[LAW_SATURATED] = clamped ? 1.0 : 0.0;
    return clamped;
}

int hero_law_actuation(double *ls, const double *lc, const double *x, const double *ref,
                       const double *ff, int integrate) {
    double s, c;
    hero_sincos_steps(x[8], &s, &c);
    return hero_law_actuation_cs(ls, lc, x, ref, ff, integrate, c, s);
}

void hero_law_reset_on_ground(double *ls, const double *lc, const double *command) {
    double a = lc[LAWC_ALPHA];
    double *ua = ls + LAW_SERVO0;
    for (int i = 0; i < 5; i++) ua[i] += a * (command[i] - ua[i]);
    for (int i = 0; i < 5; i++) ls[LAW_CMD0 + i] = command[i];
    ls[LAW_INT_X] = ls[LAW_INT_Y] = ls[LAW_INT_Z] = ls[LAW_INT_YAW] = 0.0;
}

void hero_law_bench(double *ls, const double *lc, const double *x, const double *ref,
                    const double *ff, long n) {
    for (long k = 0; k < n; k++) hero_law_actuation(ls, lc, x, ref, ff, 1);
}
