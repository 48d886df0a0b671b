/* The plant and the control law of a pack of four vehicles (pack.h), lane by lane the operations of
 * hero_plant_step (plant.c) and hero_law_actuation_cs (law.c) in the same order: the same bits.
 * Compiled as they are (no fast-math, no FMA contraction). */
#include "pack.h"

/* hero_vd_round_half_away of the four lanes, HERO_VN at a time */
static inline hero_v4d round4(hero_v4d u) {
    for (int h = 0; h < HERO_PACK; h += HERO_VN) {
        hero_vd v;
        __builtin_memcpy(&v, (double *)&u + h, sizeof v);
        v = hero_vd_round_half_away(v);
        __builtin_memcpy((double *)&u + h, &v, sizeof v);
    }
    return u;
}
/* hero_sincos_steps_vd of the four lanes, HERO_VN at a time */
static inline void sincos4(hero_v4d b, hero_v4d *s, hero_v4d *c) {
    for (int h = 0; h < HERO_PACK; h += HERO_VN) {
        hero_vd vb, vs, vc;
        __builtin_memcpy(&vb, (double *)&b + h, sizeof vb);
        hero_sincos_steps_vd(vb, &vs, &vc);
        __builtin_memcpy((double *)s + h, &vs, sizeof vs);
        __builtin_memcpy((double *)c + h, &vc, sizeof vc);
    }
}

void hero_pack_spread_gains(hero_pack *p, const double *lc) {
    for (int k = 0; k < 4 * HERO_LAW_MAX_STATES; k++) {
        st(p->gk[k], bc(lc[LAWC_GK0 + k]));
        st(p->gm[k], bc(lc[LAWC_GM0 + k]));  /* (bits copied: a mask is not computed with) */
    }
}

int hero_pack_law(hero_pack *p, const double *lc) {
    int n = (int)lc[LAWC_N];
    int lag = n > 11, integral = n > 16;
    hero_v4d c = ld(p->cs[0]), s = ld(p->cs[1]);
    hero_v4d r[11], f[5], d[HERO_LAW_MAX_STATES];
    for (int k = 0; k < 11; k++) r[k] = P(guid, GD_REF0 + k);
    for (int k = 0; k < 5; k++) f[k] = P(guid, GD_FF0 + k);
#define X(K) P(plant, PLANT_X + (K))
    hero_v4d ex = X(0) - r[0];
    hero_v4d ey = X(1) - r[1];
    hero_v4d n2 = ex * ex + ey * ey;
    hero_v4m big = n2 > lc[LAWC_MAX_POS2];
    if (lanes(big)) {
        hero_v4d k = lc[LAWC_MAX_POS] / vsqrt(n2);
        ex = sel(big, ex * k, ex);
        ey = sel(big, ey * k, ey);
    }
    hero_v4d evx = X(3) - r[3];
    hero_v4d evy = X(4) - r[4];
    n2 = evx * evx + evy * evy;
    big = n2 > lc[LAWC_MAX_VEL2];
    if (lanes(big)) {
        hero_v4d k = lc[LAWC_MAX_VEL] / vsqrt(n2);
        evx = sel(big, evx * k, evx);
        evy = sel(big, evy * k, evy);
    }
    hero_v4d d8 = X(8) - r[8];  /* hero_remainder_turn lane by lane */
    int short_way = lanes(vabs(d8) <= HERO_HALF_TURN);
    if (short_way != ALL_LANES)
        for (int j = 0; j < HERO_PACK; j++)
            if (!(short_way >> j & 1)) d8[j] = remainder(d8[j], HERO_W360);
    d[0] = c * ex + s * ey;
    d[1] = c * ey - s * ex;
    d[2] = X(2) - r[2];
    d[3] = c * evx + s * evy;
    d[4] = c * evy - s * evx;
    d[5] = X(5) - r[5];
    d[6] = X(6) - r[6];
    d[7] = X(7) - r[7];
    d[8] = d8;
    d[9] = X(9) - r[9];
    d[10] = X(10) - r[10];
#undef X
    hero_v4d ua[5];
    if (lag)
        for (int i = 0; i < 5; i++) {
            ua[i] = P(law, LAW_SERVO0 + i);
            d[11 + i] = ua[i] - f[i];
        }
    hero_v4d ix = P(law, LAW_INT_X), iy = P(law, LAW_INT_Y), iz = P(law, LAW_INT_Z), iyaw = P(law, LAW_INT_YAW);
    if (integral) {
        d[16] = c * ix + s * iy;
        d[17] = c * iy - s * ix;
        d[18] = iz;
        d[19] = iyaw;
    }
    /* f - (t0 + t1 + ...) over the gains compile_law keeps, in column order: the four grouped inputs'
     * terms over their shared columns, a left-out gain's term masked to +0.0, and the solo input's
     * (law_layout.py); one design for the pack, so each gain and mask is the same for the four lanes */
    hero_v4d acc[4] = {{0.0}}, solo = bc(0.0);
    for (long t = (long)lc[LAWC_GFIRST]; t < HERO_LAW_MAX_STATES; t++) {
        hero_v4d dj = d[(long)lc[LAWC_GCOL0 + t]];
#pragma GCC unroll 4
        for (int q = 0; q < 4; q++)  /* (the four sums in registers) */
            acc[q] = acc[q] + (hero_v4d)((hero_v4m)(P(gk, 4 * t + q) * dj) & (hero_v4m)P(gm, 4 * t + q));
    }
    for (long t = (long)lc[LAWC_SFIRST]; t < HERO_LAW_MAX_STATES; t++)
        solo = solo + lc[LAWC_SK0 + t] * d[(long)lc[LAWC_SCOL0 + t]];
    hero_v4d sum[5];
    sum[(long)lc[LAWC_SOLO]] = solo;
    for (int q = 0; q < 4; q++) sum[(long)lc[LAWC_GROUP0 + q]] = acc[q];
    /* the commands: f - sum clamped to the bounds (satura's order: below LO, else above HI), rounded
     * half away from zero; the cyclic holds its last command within HOLD */
    hero_v4m clamped = {0};
    hero_v4d u[5], o[5];
    for (int i = 0; i < 5; i++) {
        hero_v4d ui = f[i] - sum[i];
        double lo = lc[LAWC_LO0 + i], hi = lc[LAWC_HI0 + i];
        hero_v4m below = ui < lo, above = ui > hi;
        ui = sel(below, bc(lo), sel(above, bc(hi), ui));
        clamped |= below | above;
        u[i] = ui;
        o[i] = round4(ui);
    }
    double hold = lc[LAWC_HOLD];
    if (hold > 0) {
        hero_v4d c1 = P(law, LAW_CMD0 + 1), c2 = P(law, LAW_CMD0 + 2);
        o[1] = sel(vabs(u[1] - c1) < hold, c1, o[1]);
        o[2] = sel(vabs(u[2] - c2) < hold, c2, o[2]);
    }
    if (lag) {
        double a = lc[LAWC_ALPHA];
        for (int i = 0; i < 5; i++) st(p->law[LAW_SERVO0 + i], ua[i] + a * (o[i] - ua[i]));
    }
    hero_v4m grow = (P(plant, PLANT_ON_GROUND) == 0.0) & ~clamped;
    if (integral && lanes(grow)) {
        double T = lc[LAWC_T], lim = lc[LAWC_MAX_INT], ylim = lc[LAWC_MAX_INT_YAW];
        hero_v4d nx = ix + T * ex;
        hero_v4d ny = iy + T * ey;
        n2 = nx * nx + ny * ny;
        big = n2 > lc[LAWC_MAX_INT2];
        if (lanes(big)) {
            hero_v4d k = lim / vsqrt(n2);
            nx = sel(big, nx * k, nx);
            ny = sel(big, ny * k, ny);
        }
        hero_v4d nz = iz + T * d[2];
        hero_v4d nyaw = iyaw + T * d8;
        nz = sel(nz > lim, bc(lim), sel(nz < -lim, bc(-lim), nz));
        nyaw = sel(nyaw > ylim, bc(ylim), sel(nyaw < -ylim, bc(-ylim), nyaw));
        st(p->law[LAW_INT_X], sel(grow, nx, ix));
        st(p->law[LAW_INT_Y], sel(grow, ny, iy));
        st(p->law[LAW_INT_Z], sel(grow, nz, iz));
        st(p->law[LAW_INT_YAW], sel(grow, nyaw, iyaw));
    }
    for (int i = 0; i < 5; i++) st(p->law[LAW_CMD0 + i], o[i]);
    st(p->law[LAW_SATURATED], sel(clamped, bc(1.0), bc(0.0)));
    return lanes(clamped);
}

void hero_pack_plant(hero_pack *p) {
#define S(K) P(plant, PLANT_##K)
#define C(K) P(plant_c, PLANTC_##K)
#define STORE(K, v) st(p->plant[PLANT_##K], v)
    hero_v4d a = C(ALPHA), ua[5];
    hero_v4m servo_free = a == 1.0;  /* the inputs act at once: the command itself, as plant.c takes it */
    for (int i = 0; i < 5; i++) {
        hero_v4d v = P(plant, PLANT_UA0 + i), ui = P(law, LAW_CMD0 + i);
        ua[i] = sel(servo_free, ui, v + a * (ui - v));
        st(p->plant[PLANT_UA0 + i], ua[i]);
    }
    hero_v4d spc = ua[0], spx = ua[1], spy = ua[2], sph = ua[3], sth = ua[4];
    hero_v4d T = C(T), zero = bc(0.0);
    /* 1. rotor speed */
    hero_v4d wr_ratio = S(WR) / C(E1);
    hero_v4d Wr = S(WR) + C(K1) * sth - C(K2) * wr_ratio * wr_ratio * spc;
    Wr = sel(Wr < 0.0, zero, Wr);
    STORE(WR, Wr);
    /* 2-3. vertical */
    hero_v4d drag = C(DRAG);
    hero_v4d vz = S(VZ) + spc * C(C_LIFT) * Wr - C(GT) - drag * (S(VZ) - S(WIND_Z)) * T;
    hero_v4d z = S(Z) + vz * T;
    /* 4-5. rates */
    hero_v4d Wx = spx * C(RX);
    hero_v4d Wy = spy * C(RY);
    hero_v4d Wz = S(WZ) + (Wr * (spc - C(E7)) * C(C_YAW_COL) + (sph - C(E8)) * C(C_YAW_TAIL));
    /* 6. ground contact: the touchdown speed is py_min(vz, 0.0) (vz unless 0.0 < vz) on the step that lands */
    hero_v4m on_ground = z <= 0.0;
    hero_v4m lands = on_ground & (S(ON_GROUND) == 0.0) & ~(0.0 < vz);
    STORE(TOUCHDOWN, sel(lands, vz, zero));
    z = sel(on_ground, zero, z);
    vz = sel(on_ground, zero, vz);
    Wx = sel(on_ground, zero, Wx);
    Wy = sel(on_ground, zero, Wy);
    Wz = sel(on_ground, zero, Wz);
    /* 7-8. roll/pitch increments, yaw */
    hero_v4d bx = S(BX) + Wx * T;
    hero_v4d by = S(BY) + Wy * T;
    hero_v4d Bz = S(BZ) + Wz * T;
    int wrap = lanes((Bz > HERO_HALF_TURN) | (Bz <= -HERO_HALF_TURN));
    if (wrap)
        for (int j = 0; j < HERO_PACK; j++)
            if (wrap >> j & 1) Bz[j] = hero_normalize_steps(Bz[j]);
    /* the sines and cosines of this step's rotation (9., its angle in steps) and of the yaw (11.) */
    hero_v4d rot = Wz * T, sa, ca, sy, cy;
    hero_v4m turned = rot != 0.0;
    sincos4(rot, &sa, &ca);
    sincos4(Bz, &sy, &cy);
    hero_v4d Bx = sel(turned, by * sa + bx * ca, bx);
    hero_v4d By = sel(turned, by * ca - bx * sa, by);
    /* 10. accelerations in the helicopter frame */
    hero_v4d g = C(G);
    hero_v4d axh = HERO_RAD_PER_STEP * By * g;
    hero_v4d ayh = -HERO_RAD_PER_STEP * Bx * g - (sph - C(SPH_NEUTRAL)) * C(C_SIDE);
    /* 12-13. horizontal */
    hero_v4d vx = sel(on_ground, zero, S(VX) + (axh * cy - ayh * sy - drag * (S(VX) - S(WIND_X))) * T);
    hero_v4d vy = sel(on_ground, zero, S(VY) + (axh * sy + ayh * cy - drag * (S(VY) - S(WIND_Y))) * T);
    STORE(X, S(X) + vx * T);
    STORE(Y, S(Y) + vy * T);
    STORE(Z, z); STORE(VX, vx); STORE(VY, vy); STORE(VZ, vz);
    STORE(BX, Bx); STORE(BY, By); STORE(BZ, Bz);
    STORE(WX, Wx); STORE(WY, Wy); STORE(WZ, Wz);
    STORE(ON_GROUND, sel(on_ground, bc(1.0), zero));
    STORE(TRIG_BZ, Bz); STORE(COS_YAW, cy); STORE(SIN_YAW, sy);
#undef S
#undef C
#undef STORE
}
