/* The Kalman estimator: model/estimator.py KalmanEstimator.update, line by line (the
 * sensors' measure first, as the Python calls it; then predict, then correct).
 *
 *   int hero_estimator_update(double *es, const double *ec, const double *mc, double *ss,
 *                             const double *sc, const double *plant, const double *command);
 *       es: EST_COUNT state slots (estimator_layout.py), the on-board model at es + EST_MODEL0;
 *       ec: ESTC_COUNT constants followed by 3 * ec[ESTC_NKV] per-phase vertical gains;
 *       mc: the on-board model's plant constants (PLANTC_*); ss, sc: the sensors' state and
 *       constants (sensors_layout.py), measured here; plant: the true plant's state;
 *       command: the 5 inputs just commanded. Returns hero_sensors_measure's value (the noise
 *       rows left), or HERO_NEED_NOISE with nothing changed.
 *   void hero_estimator_bench(double *es, const double *ec, const double *mc, double *ss,
 *                             const double *sc, const double *plant, const double *command, long n);
 *       n updates, the sensors' noise block reused from its start when used up (timing only).
 * The truth estimator has no code: its estimate is the plant's own state array.
 */
#include "physics.h"

#define HISTORY ((EST_COUNT - EST_H0) / 6)

/* KalmanEstimator._correct: a horizontal correction c (x, vx, y, vy, dx, dy) added */
static void correct(double *m, double *d, const double *c, int model_on_ground) {
    m[PLANT_X] += c[0];
    m[PLANT_VX] += c[1];
    m[PLANT_Y] += c[2];
    m[PLANT_VY] += c[3];
    if (!model_on_ground) {
        d[0] += c[4];
        d[1] += c[5];
    }
}

/* KalmanEstimator._apply_pending: one more share of the last GPS sample's horizontal correction */
static void apply_pending(double *es, double *m, double *d, int model_on_ground) {
    correct(m, d, es + EST_PEND0, model_on_ground);
    es[EST_PEND_LEFT] -= 1.0;
}

int hero_estimator_update(double *es, const double *ec, const double *mc, double *ss,
                          const double *sc, const double *plant, const double *command) {
    int left = hero_sensors_measure(ss, sc, plant);
    if (left < 0) return left;
    double *m = es + EST_MODEL0;
    double T = ec[ESTC_T];
    double *d = es + EST_D0;
    hero_plant_step(m, mc, command);
    int model_on_ground = m[PLANT_ON_GROUND] != 0.0;
    if (model_on_ground) {
        d[0] = d[1] = d[2] = 0.0;
    } else {
        double dx = d[0], dy = d[1], dz = d[2];
        m[PLANT_VX] += dx * T;
        m[PLANT_VY] += dy * T;
        m[PLANT_VZ] += dz * T;
        m[PLANT_X] += dx * T * T;
        m[PLANT_Y] += dy * T * T;
        m[PLANT_Z] += dz * T * T;
    }
    int latency = (int)ec[ESTC_LATENCY];
    int head = (int)es[EST_H_HEAD], hlen = (int)es[EST_H_LEN];
    if (latency) {  /* deque(maxlen=latency + 1).append */
        if (hlen == latency + 1) { head = (head + 1) % HISTORY; hlen--; }
        double *h = es + EST_H0 + ((head + hlen) % HISTORY) * 6;
        h[0] = m[PLANT_X]; h[1] = m[PLANT_Y]; h[2] = m[PLANT_Z];
        h[3] = m[PLANT_VX]; h[4] = m[PLANT_VY]; h[5] = m[PLANT_VZ];
        hlen++;
        es[EST_H_HEAD] = head; es[EST_H_LEN] = hlen;
    }
    int nkv = (int)ec[ESTC_NKV];
    if (ss[SENS_ON_GROUND] != 0.0) {
        m[PLANT_Z] = m[PLANT_VX] = m[PLANT_VY] = m[PLANT_VZ] = 0.0;
        d[0] = d[1] = d[2] = 0.0;
        es[EST_SINCE] = nkv;
        es[EST_PEND_LEFT] = 0.0;
    } else if (ss[SENS_GPS_NEW] != 0.0) {
        while (es[EST_PEND_LEFT] != 0.0) apply_pending(es, m, d, model_on_ground);
        double past[6];
        if (latency) {
            const double *h = es + EST_H0 + head * 6;
            for (int i = 0; i < 6; i++) past[i] = h[i];
        } else {
            past[0] = m[PLANT_X]; past[1] = m[PLANT_Y]; past[2] = m[PLANT_Z];
            past[3] = m[PLANT_VX]; past[4] = m[PLANT_VY]; past[5] = m[PLANT_VZ];
        }
        const double *gps = ss + SENS_GPS0;
        double epx = gps[0] - past[0], evx = gps[3] - past[3], epy = gps[1] - past[1], evy = gps[4] - past[4];
        if (ec[ESTC_ADAPTIVE] != 0.0) {  /* calm air or not, by the innovations' mean square */
            double square = 0.25 * ((epx * epx + epy * epy) / ec[ESTC_VAR_P] + (evx * evx + evy * evy) / ec[ESTC_VAR_V]);
            es[EST_INNOV] += ec[ESTC_INNOV_W] * (square - es[EST_INNOV]);
            if (es[EST_CALM] != 0.0)
                es[EST_CALM] = es[EST_INNOV] <= ec[ESTC_CALM_ABOVE] ? 1.0 : 0.0;
            else
                es[EST_CALM] = es[EST_INNOV] < ec[ESTC_CALM_BELOW] ? 1.0 : 0.0;
        }
        const double *kh = ec + (es[EST_CALM] != 0.0 ? ESTC_KC00 : ESTC_KH00);  /* KH00, KH01, .. KH21 */
        double k00 = kh[0], k01 = kh[1], k10 = kh[2], k11 = kh[3], k20 = kh[4], k21 = kh[5];
        double c[6] = {k00 * epx + k01 * evx, k10 * epx + k11 * evx, k00 * epy + k01 * evy,
                       k10 * epy + k11 * evy, k20 * epx + k21 * evx, k20 * epy + k21 * evy};
        if (ec[ESTC_SPREAD] != 0.0) {
            double share = ec[ESTC_SHARE];
            for (int i = 0; i < 6; i++) es[EST_PEND0 + i] = c[i] = c[i] * share;
            es[EST_PEND_LEFT] = ec[ESTC_SPREAD];
        }
        correct(m, d, c, model_on_ground);
        double eh = ss[SENS_HEIGHT] - m[PLANT_Z], eg = gps[2] - past[2], ev = gps[5] - past[5];
        const double *kv = ec + ESTC_KVG00;
        m[PLANT_Z] += kv[0] * eh + kv[1] * eg + kv[2] * ev;
        m[PLANT_VZ] += kv[3] * eh + kv[4] * eg + kv[5] * ev;
        if (!model_on_ground) d[2] += kv[6] * eh + kv[7] * eg + kv[8] * ev;
        es[EST_SINCE] = 1.0;
    } else {
        if (es[EST_PEND_LEFT] != 0.0) apply_pending(es, m, d, model_on_ground);
        int since = (int)es[EST_SINCE];
        const double *kv;
        if (since < nkv) {
            kv = ec + ESTC_COUNT + 3 * since;
            es[EST_SINCE] = since + 1;
        } else {
            kv = ec + ESTC_KVA0;
        }
        double eh = ss[SENS_HEIGHT] - m[PLANT_Z];
        m[PLANT_Z] += kv[0] * eh;
        m[PLANT_VZ] += kv[1] * eh;
        if (!model_on_ground) d[2] += kv[2] * eh;
    }
    if (ss[SENS_ATT_OK] != 0.0) {
        double ka = ec[ESTC_KATT];
        m[PLANT_BX] += ka * (ss[SENS_ATT0] - m[PLANT_BX]);
        m[PLANT_BY] += ka * (ss[SENS_ATT1] - m[PLANT_BY]);
        double ey = hero_remainder_turn(ss[SENS_ATT2] - m[PLANT_BZ]);
        double er = ss[SENS_RATE2] - m[PLANT_WZ];
        m[PLANT_BZ] = hero_remainder_turn(m[PLANT_BZ] + ec[ESTC_KY00] * ey + ec[ESTC_KY01] * er);
        m[PLANT_WZ] += ec[ESTC_KY10] * ey + ec[ESTC_KY11] * er;
    }
    if (ss[SENS_ROTOR_OK] != 0.0) m[PLANT_WR] += ec[ESTC_KROT] * (ss[SENS_ROTOR] - m[PLANT_WR]);
    if (m[PLANT_Z] < 0.0) m[PLANT_Z] = 0.0;
    return left;
}

void hero_estimator_bench(double *es, const double *ec, const double *mc, double *ss,
                          const double *sc, const double *plant, const double *command, long n) {
    for (long k = 0; k < n; k++)
        if (hero_estimator_update(es, ec, mc, ss, sc, plant, command) < 2) ss[SENS_ROW] = 0.0;
}
