/* One control period of N independent HERO vehicles flying one waypoint list: the
 * pattern pilot's pushes, the DSP's waypoint sequencing, the two-phase guidance, the
 * exact-kappa LQR with satura, and the MARVIN plant -- each line the same arithmetic,
 * in the same order, as the single-vehicle Python (model/helicopter.py,
 * model/controller.py, model/guidance.py, sitl/core/vehicle.py, tools/fly.py's
 * PatternPilot). Compiled without fast-math and without FMA contraction so that each
 * operation rounds as Python's floats do. The field indexes (S_*, I_*, P_*, G_*) are
 * prepended by sitl/core/batch.py, which owns the layout. */
#include <math.h>
#include <stdint.h>

#define W360 4096.0
#define HALF_TURN 2048.0
#define RAD_PER_STEP (2.0 * M_PI / W360)

enum { MODE_IDLE = 0, MODE_HOLD = 1, MODE_VERTICAL = 2, MODE_GOTO = 3 };
enum { PH_LANDED = 0, PH_TAKING_OFF = 1, PH_FLYING = 2, PH_DONE = 3 };

/* one vehicle's fields are contiguous (array of structures): a step touches one small block */
#define SV(f) S[i * S_COUNT + (f)]
#define IV(f) I[i * I_COUNT + (f)]
#define PV(f) P[i * P_COUNT + (f)]

static double clampd(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }
static double pymin(double a, double b) { return b < a ? b : a; }

static double normalize_steps(double steps) {
    double w = fmod(steps, W360);
    if (w > HALF_TURN) w -= W360;
    else if (w <= -HALF_TURN) w += W360;
    return w;
}

/* sitl.core.vehicle.Vehicle._flows_on for waypoint a flown from (sx, sy), next waypoint b (or none) */
static int flows_on(const double *W, int a, int b, double sx, double sy, const double *G) {
    if (b < 0) return 0;
    const double *wa = W + 5 * a, *wb = W + 5 * b;
    if (fabs(wb[2] - wa[2]) > G[G_TOL_Z]) return 0;
    if (!isnan(wb[3]) && (isnan(wa[3]) || fabs(remainder(wb[3] - wa[3], W360)) > G[G_HEADING_TOL])) return 0;
    double ax = wa[0] - sx, ay = wa[1] - sy, bx = wb[0] - wa[0], by = wb[1] - wa[1];
    double na = hypot(ax, ay), nb = hypot(bx, by);
    if (na < 1e-6 || nb < 1e-6) return 1;
    return (ax * bx + ay * by) / (na * nb) >= G[G_PASS_COS];
}

static void start_from(double *S, int32_t *I, int64_t n, int64_t i, int keep_speed) {
    if (IV(I_GMODE) == MODE_IDLE) {
        SV(S_RX) = SV(S_X); SV(S_RY) = SV(S_Y); SV(S_RZ) = SV(S_Z); SV(S_RYAW) = SV(S_BZ);
    }
    if (!keep_speed) { SV(S_RVX) = SV(S_RVY) = SV(S_RVZ) = 0.0; SV(S_CARROT) = 0.0; }
}

static void hold(double *S, int32_t *I, int64_t n, int64_t i) {
    start_from(S, I, n, i, 0);
    SV(S_RX) = SV(S_X); SV(S_RY) = SV(S_Y); SV(S_RZ) = SV(S_Z); SV(S_RYAW) = SV(S_BZ);
    SV(S_TX) = SV(S_RX); SV(S_TY) = SV(S_RY); SV(S_TZ) = SV(S_RZ); SV(S_TYAW) = SV(S_RYAW);
    IV(I_GMODE) = MODE_HOLD; IV(I_GPHASE) = 0; IV(I_ARRIVED) = 1;
}

static void fly_to(double *S, int32_t *I, const double *W, const double *G, int64_t n, int64_t i,
                   int a, double sx, double sy) {
    const double *w = W + 5 * a;
    int next = IV(I_PUSHED) > IV(I_POPPED) ? IV(I_POPPED) : -1;
    int pass = flows_on(W, a, next, sx, sy, G);
    int continuing = IV(I_GMODE) == MODE_GOTO && IV(I_GPHASE) == 2 && IV(I_PASS);
    start_from(S, I, n, i, continuing);
    SV(S_TX) = w[0]; SV(S_TY) = w[1]; SV(S_TZ) = w[2]; SV(S_TYAW) = isnan(w[3]) ? SV(S_RYAW) : w[3];
    SV(S_ACCEPT) = w[4];
    IV(I_PASS) = pass;
    IV(I_GMODE) = MODE_GOTO; IV(I_GPHASE) = 1; IV(I_ARRIVED) = 0;
    SV(S_START_X) = sx; SV(S_START_Y) = sy; SV(S_LEG_X) = w[0]; SV(S_LEG_Y) = w[1];
}

static void advance_carrot(double *S, int32_t *I, const double *G, int64_t n, int64_t i,
                           double x, double y, double tx, double ty) {
    double T = G[G_T];
    double ex = tx - SV(S_RX), ey = ty - SV(S_RY);
    double remaining = hypot(ex, ey);
    if (remaining <= 1e-9) {
        SV(S_RX) = tx; SV(S_RY) = ty; SV(S_RVX) = 0.0; SV(S_RVY) = 0.0; SV(S_CARROT) = 0.0;
        return;
    }
    double wanted = pymin(SV(S_SPEED), G[G_SPEED_CAP]);
    if (!IV(I_PASS)) wanted = pymin(wanted, sqrt(2.0 * G[G_ACCEL] * remaining));
    double lead = hypot(SV(S_RX) - x, SV(S_RY) - y);
    wanted *= clampd((G[G_MAX_LEAD] - lead) / (0.5 * G[G_MAX_LEAD]), 0.0, 1.0);
    double speed = SV(S_CARROT);
    double dv = G[G_ACCEL] * T;
    speed = clampd(wanted, speed - 2.0 * dv, speed + dv);
    SV(S_CARROT) = speed;
    double advance = speed * T;
    if (advance >= remaining) {
        SV(S_RX) = tx; SV(S_RY) = ty; SV(S_RVX) = 0.0; SV(S_RVY) = 0.0;
        if (!IV(I_PASS)) SV(S_CARROT) = 0.0;
        return;
    }
    double ux = ex / remaining, uy = ey / remaining;
    SV(S_RX) += ux * advance;
    SV(S_RY) += uy * advance;
    SV(S_RVX) = ux * speed; SV(S_RVY) = uy * speed;
}

/* model.guidance.TwoPhaseGuidance.reference for modes VERTICAL and GOTO (HOLD: the reference as it is) */
static void reference(double *S, int32_t *I, const double *G, int64_t n, int64_t i) {
    int mode = IV(I_GMODE);
    if (mode != MODE_GOTO && mode != MODE_VERTICAL) return;
    double T = G[G_T];
    double x = SV(S_X), y = SV(S_Y), z = SV(S_Z), yaw = SV(S_BZ);
    double tx = SV(S_TX), ty = SV(S_TY), tz = SV(S_TZ), tyaw = SV(S_TYAW);
    if (SV(S_RZ) != tz) {
        double rate = G[G_CLIMB_RATE] * T;
        double stepz = clampd(tz - SV(S_RZ), -rate, rate);
        if (fabs(SV(S_RZ) + stepz - z) > G[G_Z_LEAD] && fabs(SV(S_RZ) + stepz - z) > fabs(SV(S_RZ) - z)) stepz = 0.0;
        SV(S_RZ) += stepz;
        SV(S_RVZ) = stepz / T;
    } else {
        SV(S_RVZ) = 0.0;
    }
    if (SV(S_RYAW) != tyaw) {
        double rate = G[G_YAW_RATE] * T;
        double stepy = clampd(remainder(tyaw - SV(S_RYAW), W360), -rate, rate);
        double lead = remainder(SV(S_RYAW) + stepy - yaw, W360);
        if (fabs(lead) > G[G_YAW_LEAD] && fabs(lead) > fabs(remainder(SV(S_RYAW) - yaw, W360))) stepy = 0.0;
        SV(S_RYAW) = remainder(SV(S_RYAW) + stepy, W360);
        if (fabs(remainder(tyaw - SV(S_RYAW), W360)) < 1e-9) SV(S_RYAW) = tyaw;
    }
    if (mode == MODE_VERTICAL) {
        IV(I_ARRIVED) = fabs(z - tz) <= G[G_TOL_Z];
        return;
    }
    if (IV(I_GPHASE) == 1 && fabs(z - tz) <= G[G_TOL_Z] && fabs(remainder(tyaw - yaw, W360)) <= G[G_HEADING_TOL])
        IV(I_GPHASE) = 2;
    if (IV(I_GPHASE) == 2) {
        if (SV(S_RX) != tx || SV(S_RY) != ty || SV(S_CARROT) != 0.0) advance_carrot(S, I, G, n, i, x, y, tx, ty);
        int inside;
        if (!isnan(SV(S_ACCEPT))) inside = hypot(x - tx, y - ty) <= SV(S_ACCEPT);
        else inside = fabs(x - tx) <= G[G_TOL_XY] && fabs(y - ty) <= G[G_TOL_XY];
        IV(I_ARRIVED) = inside && fabs(z - tz) <= G[G_TOL_Z];
    }
}

static void limited(double *a, double *b, double limit) {
    /* hypot only near or beyond the limit: well inside it (squared norm below the squared
     * limit by far more than rounding) the pair is kept either way */
    if (*a * *a + *b * *b < limit * limit * (1.0 - 1e-9)) return;
    double norm = hypot(*a, *b);
    if (norm > limit) { double s = limit / norm; *a = *a * s; *b = *b * s; }
}

/* model.controller.LqrController.actuation with ExactKappa: u = satura(u^h - K0 T(psi) d) */
static void actuation(double *S, int32_t *I, const double *P, const double *G, const double *K,
                      const int32_t *terms, int64_t n, int64_t i, double *u) {
    double ex = SV(S_X) - SV(S_RX), ey = SV(S_Y) - SV(S_RY);
    limited(&ex, &ey, G[G_MAX_POS_ERR]);
    double evx = SV(S_VX) - SV(S_RVX), evy = SV(S_VY) - SV(S_RVY);
    limited(&evx, &evy, G[G_MAX_VEL_ERR]);
    double eyaw = SV(S_BZ) - SV(S_RYAW);
    if (eyaw > HALF_TURN || eyaw <= -HALF_TURN) eyaw = remainder(eyaw, W360);
    double c = SV(S_COS_YAW), s = SV(S_SIN_YAW);
    double d[11] = {c * ex + s * ey, c * ey - s * ex, SV(S_Z) - SV(S_RZ), c * evx + s * evy, c * evy - s * evx,
                    SV(S_VZ) - SV(S_RVZ), SV(S_BX) - 0.0, SV(S_BY) - 0.0, eyaw, SV(S_WZ) - 0.0,
                    SV(S_WR) - PV(P_HOVER_RPM)};
    int clamped = 0;
    /* terms[0..5]: where each row's gains start in a vehicle's row of K (terms[5]: how many in
     * all); terms[6 + t]: the state gain t multiplies. These are the gains the compiled control
     * law keeps (model/controller.py compile_feedback); a vehicle's left-out gain is an exact zero. */
    const double *k = K + i * terms[5];
    for (int r = 0; r < 5; r++) {
        int t0 = terms[r], t1 = terms[r + 1];
        double acc = 0.0;
        if (t1 > t0) {
            acc = k[t0] * d[terms[6 + t0]];
            for (int t = t0 + 1; t < t1; t++) acc = acc + k[t] * d[terms[6 + t]];
        }
        double v = PV(P_UH0 + r) - acc;
        double lo = G[G_LO0 + r], hi = G[G_HI0 + r];
        if (v < lo) { v = lo; clamped = 1; }
        else if (v > hi) { v = hi; clamped = 1; }
        u[r] = v >= 0 ? (double)(int64_t)(v + 0.5) : -(double)(int64_t)(0.5 - v);
    }
    IV(I_SATURATED) = clamped;
}

/* model.helicopter.HelicopterModel.step */
static void plant_step(double *S, int32_t *I, const double *P, double T, int64_t n, int64_t i, const double *u) {
    double a = PV(P_ALPHA), spc, spx, spy, sph, sth;
    if (a == 1.0) {
        spc = SV(S_UA0) = u[0]; spx = SV(S_UA1) = u[1]; spy = SV(S_UA2) = u[2];
        sph = SV(S_UA3) = u[3]; sth = SV(S_UA4) = u[4];
    } else {
        spc = SV(S_UA0) = SV(S_UA0) + a * (u[0] - SV(S_UA0));
        spx = SV(S_UA1) = SV(S_UA1) + a * (u[1] - SV(S_UA1));
        spy = SV(S_UA2) = SV(S_UA2) + a * (u[2] - SV(S_UA2));
        sph = SV(S_UA3) = SV(S_UA3) + a * (u[3] - SV(S_UA3));
        sth = SV(S_UA4) = SV(S_UA4) + a * (u[4] - SV(S_UA4));
    }
    double wr_ratio = SV(S_WR) / PV(P_E1);
    double Wr = SV(S_WR) = SV(S_WR) + PV(P_K1) * sth - PV(P_K2) * wr_ratio * wr_ratio * spc;
    double vz = SV(S_VZ) + spc * PV(P_C_LIFT) * Wr - PV(P_GT);
    double z = SV(S_Z) + vz * T;
    double Wx = spx * PV(P_RX);
    double Wy = spy * PV(P_RY);
    double Wz = SV(S_WZ) + (Wr * (spc - PV(P_E7)) * PV(P_C_YAW_COL) + (sph - PV(P_E8)) * PV(P_C_YAW_TAIL));
    int on_ground = z <= 0.0;
    if (on_ground) z = vz = Wx = Wy = Wz = 0.0;
    double bx = SV(S_BX) + Wx * T;
    double by = SV(S_BY) + Wy * T;
    double Bz = SV(S_BZ) + Wz * T;
    if (Bz > HALF_TURN || Bz <= -HALF_TURN) Bz = normalize_steps(Bz);
    double rot = Wz * T * RAD_PER_STEP, Bx, By;
    if (rot != 0.0) {
        double sa, ca;
        sincos(rot, &sa, &ca);
        Bx = by * sa + bx * ca;
        By = by * ca - bx * sa;
    } else {
        Bx = bx; By = by;
    }
    double g = PV(P_G);
    double axh = RAD_PER_STEP * By * g;
    double ayh = -RAD_PER_STEP * Bx * g - (sph - PV(P_SPH_NEUTRAL)) * PV(P_C_SIDE);
    double yaw = Bz * RAD_PER_STEP;
    double sy, cy;
    sincos(yaw, &sy, &cy);
    double vx, vy;
    if (on_ground) { vx = vy = 0.0; }
    else {
        vx = SV(S_VX) + (axh * cy - ayh * sy) * T;
        vy = SV(S_VY) + (axh * sy + ayh * cy) * T;
    }
    SV(S_X) += vx * T;
    SV(S_Y) += vy * T;
    SV(S_Z) = z; SV(S_VX) = vx; SV(S_VY) = vy; SV(S_VZ) = vz;
    SV(S_BX) = Bx; SV(S_BY) = By; SV(S_BZ) = Bz;
    SV(S_WX) = Wx; SV(S_WY) = Wy; SV(S_WZ) = Wz;
    SV(S_COS_YAW) = cy; SV(S_SIN_YAW) = sy;  /* the controller's cos/sin of the next step's yaw */
    IV(I_ON_GROUND) = on_ground;
}

/* tools.fly.path_distances for one point: distance to the polyline path (m + 1 points) */
static double path_distance(const double *path, int points, double x, double y, double z) {
    double best = INFINITY;
    for (int k = 0; k + 1 < points; k++) {
        const double *a = path + 3 * k, *b = a + 3;
        double abx = b[0] - a[0], aby = b[1] - a[1], abz = b[2] - a[2];
        double len2 = abx * abx + aby * aby + abz * abz;
        if (!(len2 > 0)) len2 = 1.0;
        double t = ((x - a[0]) * abx + (y - a[1]) * aby + (z - a[2]) * abz) / len2;
        t = clampd(t, 0.0, 1.0);
        double dx = x - (a[0] + t * abx), dy = y - (a[1] + t * aby), dz = z - (a[2] + t * abz);
        double dist = sqrt(dx * dx + dy * dy + dz * dz);
        if (dist < best) best = dist;
    }
    return best;
}

/* One control period of every vehicle not done. gusts: gust_block draws (3 each) per vehicle, of
 * which I_DRAW are used (the caller refills a used-up block before the step); W: m waypoints (x, y, z, heading, acceptance; NaN: none);
 * path: the polyline the tracking error is measured against (m + 1 points); track: measure it. */
int64_t batch_step(int64_t n, int32_t m, double *S, int32_t *I, const double *P, const double *G,
                   const double *K, const int32_t *terms, const double *W, const double *path, int32_t track,
                   const double *gusts, int32_t gust_block) {
    int64_t active_count = 0;
    double T = G[G_T];
    int capacity = (int)G[G_CAPACITY];
    for (int64_t i = 0; i < n; i++) {
        if (IV(I_VPHASE) == PH_DONE) continue;
        active_count++;
        /* the pattern pilot's before_step: push one waypoint if flow control allows */
        if (IV(I_PUSHED) < m && IV(I_PUSHED) - IV(I_POPPED) < capacity) {
            IV(I_PUSHED) += 1;
            if (IV(I_PUSHED) - IV(I_POPPED) == 1 && IV(I_ACTIVE) >= 0 && IV(I_VPHASE) == PH_FLYING)
                IV(I_PASS) = flows_on(W, IV(I_ACTIVE), IV(I_POPPED), SV(S_START_X), SV(S_START_Y), G);
        }
        /* Vehicle.step: take the next waypoint */
        if (IV(I_VPHASE) == PH_FLYING && IV(I_ACTIVE) < 0 && IV(I_PUSHED) > IV(I_POPPED)) {
            int a = IV(I_POPPED);
            IV(I_ACTIVE) = a;
            IV(I_POPPED) += 1;
            double sx, sy;
            if (IV(I_HAS_LEG)) { sx = SV(S_LEG_X); sy = SV(S_LEG_Y); }
            else { sx = SV(S_X); sy = SV(S_Y); }
            fly_to(S, I, W, G, n, i, a, sx, sy);
            IV(I_HAS_LEG) = 1;
            if (IV(I_START_STEP) < 0) IV(I_START_STEP) = IV(I_STEPS);
        }
        SV(S_SPEED) = IV(I_ACTIVE) >= 0 ? PV(P_WP_SPEED) : G[G_DEFAULT_SPEED];
        /* MarvinAirframe.step */
        double u[5];
        if (IV(I_GMODE) == MODE_IDLE) {
            for (int r = 0; r < 5; r++) u[r] = PV(P_IDLE0 + r);
            IV(I_SATURATED) = 0;
        } else {
            reference(S, I, G, n, i);
            actuation(S, I, P, G, K, terms, n, i, u);
        }
        for (int r = 0; r < 5; r++) SV(S_U0 + r) = u[r];
        plant_step(S, I, P, T, n, i, u);
        if (PV(P_GUST) != 0.0 && !IV(I_ON_GROUND)) {  /* MarvinAirframe.step: white acceleration noise */
            const double *a = gusts + (i * gust_block + IV(I_DRAW)) * 3;
            SV(S_VX) += a[0] * T;
            SV(S_VY) += a[1] * T;
            SV(S_VZ) += a[2] * T;
            IV(I_DRAW) += 1;
        }
        IV(I_STEPS) += 1;
        /* Vehicle.step: phase changes */
        int finished = 0;
        if (IV(I_VPHASE) == PH_TAKING_OFF && IV(I_ARRIVED)) {
            IV(I_VPHASE) = PH_FLYING;
            hold(S, I, n, i);
        } else if (IV(I_VPHASE) == PH_FLYING && IV(I_ACTIVE) >= 0 && IV(I_ARRIVED)) {
            IV(I_REACHED) += 1;
            IV(I_ACTIVE) = -1;
            if (IV(I_REACHED) == m) { IV(I_FINISH_STEP) = IV(I_STEPS); finished = 1; }
        }
        /* the pattern pilot's after_step: measure while the pattern is flown */
        if (IV(I_START_STEP) >= 0 && !finished) {
            if (track) {
                double e = path_distance(path, m + 1, SV(S_X), SV(S_Y), SV(S_Z));
                if (e > SV(S_ERR_MAX)) SV(S_ERR_MAX) = e;
                SV(S_ERR_SUM) += e;
            }
            IV(I_TRACKED) += 1;
            IV(I_SAT_COUNT) += IV(I_SATURATED);
        }
        if (finished || IV(I_STEPS) >= IV(I_TIMEOUT_STEPS)) IV(I_VPHASE) = PH_DONE;
    }
    return active_count;
}
