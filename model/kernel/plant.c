/* The MARVIN plant: model/helicopter.py HelicopterModel.step, line by line.
 *
 *   void hero_plant_step(double *s, const double *c, const double *u);
 *       s: PLANT_COUNT state slots (plant_layout.py), advanced one period in place;
 *       c: PLANTC_COUNT constants (HelicopterModel.set_params' derived values);
 *       u: the 5 commanded inputs (spc, spx, spy, sph, sth), integers as satura gives them.
 *   void hero_plant_bench(double *s, const double *c, const double *u, long n);
 *       n steps of hero_plant_step with the same u (bench/bench_kernel_physics.py).
 *
 * Every expression keeps the Python's operand order (a + b + c is (a + b) + c, x += e
 * is x + (e)); the comments number the source's equations as the Python does. */
#include "physics.h"

void hero_plant_step(double *s, const double *c, const double *u) {
    double *ua = s + PLANT_UA0;
    double a = c[PLANTC_ALPHA];
    double spc, spx, spy, sph, sth;
    if (s[PLANT_FAULTED] != 0.0) {  /* HelicopterModel._faulty_inputs */
        int stuck = (int)s[PLANT_STUCK_MASK], slow = (int)s[PLANT_SLOW_MASK];
        for (int i = 0; i < 5; i++) {
            if (stuck & (1 << i)) continue;
            double ai = (slow & (1 << i)) ? s[PLANT_SLOW_ALPHA] : a;
            ua[i] = ua[i] + ai * (u[i] - ua[i]);
        }
        spc = ua[0]; spx = ua[1]; spy = ua[2]; sph = ua[3]; sth = ua[4];
        if (s[PLANT_TAIL_LOST] != 0.0) sph = c[PLANTC_SPH_MIN];
        if (s[PLANT_ENGINE_OUT] != 0.0) sth = 0.0;
    } else if (a == 1.0) {
        spc = ua[0] = u[0]; spx = ua[1] = u[1]; spy = ua[2] = u[2]; sph = ua[3] = u[3]; sth = ua[4] = u[4];
    } else {
        spc = ua[0] = ua[0] + a * (u[0] - ua[0]);
        spx = ua[1] = ua[1] + a * (u[1] - ua[1]);
        spy = ua[2] = ua[2] + a * (u[2] - ua[2]);
        sph = ua[3] = ua[3] + a * (u[3] - ua[3]);
        sth = ua[4] = ua[4] + a * (u[4] - ua[4]);
    }
    double T = c[PLANTC_T];
    /* 1. rotor speed */
    double wr_ratio = s[PLANT_WR] / c[PLANTC_E1];
    double Wr = s[PLANT_WR] + c[PLANTC_K1] * sth - c[PLANTC_K2] * wr_ratio * wr_ratio * spc;
    if (Wr < 0.0) Wr = 0.0;
    s[PLANT_WR] = Wr;
    /* 2-3. vertical (drag on the vertical airspeed) */
    double drag = c[PLANTC_DRAG];
    double wind_z = s[PLANT_WIND_Z];
    double vz = s[PLANT_VZ] + spc * c[PLANTC_C_LIFT] * Wr - c[PLANTC_GT] - drag * (s[PLANT_VZ] - wind_z) * T;
    double z = s[PLANT_Z] + vz * T;
    /* 4. roll and pitch rates are set by the cyclic */
    double Wx = spx * c[PLANTC_RX];
    double Wy = spy * c[PLANTC_RY];
    /* 5. yaw rate: collective torque and tail rotor */
    double Wz = s[PLANT_WZ] + (Wr * (spc - c[PLANTC_E7]) * c[PLANTC_C_YAW_COL]
                               + (sph - c[PLANTC_E8]) * c[PLANTC_C_YAW_TAIL]);
    /* 6. ground contact */
    int on_ground = z <= 0.0;
    if (on_ground) {
        s[PLANT_TOUCHDOWN] = s[PLANT_ON_GROUND] != 0.0 ? 0.0 : hero_py_min(vz, 0.0);
        z = vz = Wx = Wy = Wz = 0.0;
    } else {
        s[PLANT_TOUCHDOWN] = 0.0;
    }
    /* 7. roll/pitch increments in the helicopter frame */
    double bx = s[PLANT_BX] + Wx * T;
    double by = s[PLANT_BY] + Wy * T;
    /* 8. yaw */
    double Bz = s[PLANT_BZ] + Wz * T;
    if (Bz > HERO_HALF_TURN || Bz <= -HERO_HALF_TURN) Bz = hero_normalize_steps(Bz);
    /* the sines and cosines of this step's rotation (9., its angle in steps) and of the yaw (11.), side
     * by side; the yaw's are kept for the next step's guidance and law */
    double rot = Wz * T;
    hero_vd sines, cosines;
    hero_sincos_steps_vd((hero_vd){rot, Bz}, &sines, &cosines);
    double sy = sines[1], cy = cosines[1];
    /* 9. carry roll/pitch through this step's yaw rotation */
    double Bx, By;
    if (rot != 0.0) {
        double sa = sines[0], ca = cosines[0];
        Bx = by * sa + bx * ca;
        By = by * ca - bx * sa;
    } else {
        Bx = bx; By = by;
    }
    /* 11. to the model frame */
    s[PLANT_TRIG_BZ] = Bz; s[PLANT_SIN_YAW] = sy; s[PLANT_COS_YAW] = cy;
    s[PLANT_Z] = z; s[PLANT_VZ] = vz; s[PLANT_BZ] = Bz;
    s[PLANT_WX] = Wx; s[PLANT_WY] = Wy; s[PLANT_WZ] = Wz;
    s[PLANT_ON_GROUND] = on_ground;
    s[PLANT_BX] = Bx; s[PLANT_BY] = By;
    /* 10. accelerations in the helicopter frame (small angles) */
    double g = c[PLANTC_G];
    double axh = HERO_RAD_PER_STEP * By * g;
    double ayh = -HERO_RAD_PER_STEP * Bx * g - (sph - c[PLANTC_SPH_NEUTRAL]) * c[PLANTC_C_SIDE];
    /* 12-13. horizontal */
    double vx, vy;
    if (on_ground) {
        vx = vy = 0.0;
    } else {
        vx = s[PLANT_VX] + (axh * cy - ayh * sy - drag * (s[PLANT_VX] - s[PLANT_WIND_X])) * T;
        vy = s[PLANT_VY] + (axh * sy + ayh * cy - drag * (s[PLANT_VY] - s[PLANT_WIND_Y])) * T;
    }
    s[PLANT_X] += vx * T;
    s[PLANT_Y] += vy * T;
    s[PLANT_VX] = vx; s[PLANT_VY] = vy;
}

void hero_plant_bench(double *s, const double *c, const double *u, long n) {
    for (long k = 0; k < n; k++) hero_plant_step(s, c, u);
}
