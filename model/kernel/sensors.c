/* The sensors: model/sensors.py SensorSuite.measure (and _gps), line by line.
 *
 *   int hero_sensors_measure(double *ss, const double *sc, const double *plant);
 *       ss: SENS_COUNT state slots (sensors_layout.py), this step's readings left in it;
 *       sc: SENSC_COUNT constants; plant: the true plant's PLANT_COUNT state (plant_layout.py).
 *       Returns the noise rows left in the block (refill it before the next call when fewer
 *       than sensors_layout.ROWS_PER_STEP remain), or HERO_NEED_NOISE (-1), with nothing
 *       changed, if this step needs more rows than are left.
 *   void hero_sensors_bench(double *ss, const double *sc, const double *plant, long n);
 *       n measurements, the noise block reused from its start when used up (timing only).
 */
#include "physics.h"

#define NOISE_COLUMNS SENSROW_COUNT
#define NOISE_ROWS ((SENS_COUNT - SENS_NOISE0) / NOISE_COLUMNS)
#define GPS_QUEUE ((SENS_FAULT_GPS - SENS_Q0) / 6) /* the Q slots lie between Q_LEN and FAULT_GPS */
enum { GPS_OK = 0, GPS_LOST = 1, GPS_FROZEN = 2, GPS_NOISY = 3 };

int hero_sensors_measure(double *ss, const double *sc, const double *plant) {
    long long every = (long long)sc[SENSC_EVERY];
    long long steps = (long long)ss[SENS_STEPS];
    int due = steps % every == 0;
    int row = (int)ss[SENS_ROW];
    if (NOISE_ROWS - row < 1 + due) return HERO_NEED_NOISE;
    const double *n = ss + SENS_NOISE0 + row * NOISE_COLUMNS;
    row++;
    double sa = sc[SENSC_SA], sr = sc[SENSC_SR], ba = sc[SENSC_BA], br = sc[SENSC_BR];
    ss[SENS_ATT_OK] = ss[SENS_FAULT_ATT] == 0.0;
    ss[SENS_ATT0] = plant[PLANT_BX] + ba + sa * n[0];
    ss[SENS_ATT1] = plant[PLANT_BY] + ba + sa * n[1];
    ss[SENS_ATT2] = plant[PLANT_BZ] + sa * n[2];
    ss[SENS_RATE0] = plant[PLANT_WX] + br + sr * n[3];
    ss[SENS_RATE1] = plant[PLANT_WY] + br + sr * n[4];
    ss[SENS_RATE2] = plant[PLANT_WZ] + br + sr * n[5];
    ss[SENS_ROTOR_OK] = ss[SENS_FAULT_ROTOR] == 0.0;
    ss[SENS_ROTOR] = plant[PLANT_WR] + sc[SENSC_ROTOR_NOISE] * n[6];
    ss[SENS_HEIGHT] = plant[PLANT_Z] + sc[SENSC_HEIGHT_NOISE] * n[7];
    ss[SENS_ON_GROUND] = plant[PLANT_ON_GROUND];
    int qlen = (int)ss[SENS_Q_LEN];
    if (due || qlen) {  /* SensorSuite._gps */
        int fault = (int)ss[SENS_FAULT_GPS];
        int head = (int)ss[SENS_Q_HEAD];
        if (due) {
            const double *g = ss + SENS_NOISE0 + row * NOISE_COLUMNS;
            row++;
            double scale = fault == GPS_NOISY ? sc[SENSC_NOISY_FACTOR] : 1.0;
            double sp = sc[SENSC_POS_NOISE] * scale, sv = sc[SENSC_VEL_NOISE] * scale;
            double *d = ss + SENS_DRIFT0;
            double step = sc[SENSC_DRIFT_STEP];
            if (step != 0.0) {
                d[0] += step * g[6];
                d[1] += step * g[7];
                d[2] += step * g[8];
            }
            double *q = ss + SENS_Q0 + ((head + qlen) % GPS_QUEUE) * 6;
            q[0] = plant[PLANT_X] + d[0] + sp * g[0];
            q[1] = plant[PLANT_Y] + d[1] + sp * g[1];
            q[2] = plant[PLANT_Z] + d[2] + sp * g[2];
            q[3] = plant[PLANT_VX] + sv * g[3];
            q[4] = plant[PLANT_VY] + sv * g[4];
            q[5] = plant[PLANT_VZ] + sv * g[5];
            qlen++;
        }
        ss[SENS_GPS_NEW] = 0.0;
        long long k = steps - (long long)sc[SENSC_LATENCY];
        if (k >= 0 && k % every == 0 && qlen) {
            const double *q = ss + SENS_Q0 + head * 6;
            head = (head + 1) % GPS_QUEUE;
            qlen--;
            if (fault != GPS_LOST) {
                if (fault != GPS_FROZEN) for (int i = 0; i < 6; i++) ss[SENS_GPS0 + i] = q[i];
                ss[SENS_GPS_NEW] = 1.0;
            }
        }
        ss[SENS_Q_HEAD] = head;
        ss[SENS_Q_LEN] = qlen;
    } else {
        ss[SENS_GPS_NEW] = 0.0;
    }
    ss[SENS_STEPS] = (double)(steps + 1);
    ss[SENS_ROW] = row;
    return NOISE_ROWS - row;
}

void hero_sensors_bench(double *ss, const double *sc, const double *plant, long n) {
    for (long k = 0; k < n; k++)
        if (hero_sensors_measure(ss, sc, plant) < 2) ss[SENS_ROW] = 0.0;
}
