/* The air: model/wind.py WindField.sample (mean wind, Dryden turbulence, (1 - cos) gusts),
 * turbulence_scales and _lead_lag_gain, line by line.
 *
 *   int hero_wind_sample(double *ws, const double *wc, double time_s, double z_mm,
 *                        double vx_mm_s, double vy_mm_s, double *air);
 *       ws: WIND_COUNT state slots (wind_layout.py), the filters advanced one period;
 *       wc: WINDC_COUNT constants; air: the 3 air velocity components written (model frame,
 *       mm/s; e.g. a plant state at PLANT_WIND_X). Returns the noise rows left (refill the
 *       block before the next call when none is left and turbulence is on), or
 *       HERO_NEED_NOISE with nothing changed.
 *   int hero_wind_add_gust(double *ws, double start_s, double amplitude_m_s, double duration_s,
 *                          double from_deg, double up_m_s);
 *       WindField.add_gust: 0, or -1 (nothing added) when the GUSTS slots are taken.
 *   double hero_hypot(double a, double b);
 *       math.hypot(a, b) as the wind computes it (physics.h hero_py_hypot), for the tests.
 *   void hero_wind_bench(double *ws, const double *wc, double z_mm, double vx, double vy, long n);
 *       n samples one period apart, the noise block reused from its start (timing only).
 */
#include "physics.h"

#define NOISE_ROWS ((WIND_COUNT - WIND_NOISE0) / 3)
#define GUSTS ((WIND_NOISE0 - WIND_G0) / GUST_COUNT)

/* Python's round(x) of a float: C round, then ties to even (float.__round__) */
static double py_round(double x) {
    double r = round(x);
    if (fabs(x - r) == 0.5) r = 2.0 * round(x / 2.0);
    return r;
}

/* turbulence_scales(params, height_m) -> (sigma_uv, sigma_w, L_uv, L_w) into ws */
static void turbulence_scales(double *ws, const double *wc, double height_m) {
    int kind = (int)ws[WIND_KIND];
    if (kind == 0) {
        ws[WIND_S_UV] = 0.0; ws[WIND_S_W] = 0.0; ws[WIND_L_UV] = 1.0; ws[WIND_L_W] = 1.0;
    } else if (kind == 2) {
        ws[WIND_S_UV] = ws[WIND_SIGMA]; ws[WIND_S_W] = ws[WIND_SIGMA];
        ws[WIND_L_UV] = ws[WIND_LENGTH]; ws[WIND_L_W] = ws[WIND_LENGTH];
    } else {
        double ft = wc[WINDC_FT_M];
        double h = hero_py_min(hero_py_max(height_m / ft, 10.0), 1000.0);
        double f = 0.177 + 0.000823 * h;
        double sigma_w = 0.1 * ws[WIND_W20_KT] * wc[WINDC_KNOT_M_S];
        ws[WIND_S_UV] = sigma_w / pow(f, 0.4);
        ws[WIND_S_W] = sigma_w;
        ws[WIND_L_UV] = h / pow(f, 1.2) * ft;
        ws[WIND_L_W] = h * ft;
    }
}

static double lead_lag_gain(double a, double sqrt3) {
    double b = 1.0 - a;
    double d = 1.0 - a * a;
    double s11 = 1.0 / d;
    double s12 = a * b * s11 / d;
    double s22 = (b * b * s11 + 2.0 * a * b * s12) / d;
    double c1 = sqrt3, c2 = 1.0 - sqrt3;
    return 1.0 / sqrt(c1 * c1 * s11 + 2.0 * c1 * c2 * s12 + c2 * c2 * s22);
}

int hero_wind_sample(double *ws, const double *wc, double time_s, double z_mm,
                     double vx_mm_s, double vy_mm_s, double *air) {
    double mx = ws[WIND_MEAN_X], my = ws[WIND_MEAN_Y];
    double wx = mx, wy = my, wz = 0.0;
    int row = (int)ws[WIND_ROW];
    if (ws[WIND_KIND] != 0.0) {
        if (row >= NOISE_ROWS) return HERO_NEED_NOISE;
        double airspeed = hero_py_max(hero_py_hypot(vx_mm_s - mx, vy_mm_s - my) / 1000.0, wc[WINDC_MIN_AIRSPEED]);
        double hq = wc[WINDC_HEIGHT_QUANTUM];
        double h = z_mm > 0 ? py_round(z_mm / (1000.0 * hq)) : 0.0;
        if (h != ws[WIND_SCALES_AT]) {  /* NaN (never evaluated) differs from every h */
            turbulence_scales(ws, wc, h * hq);
            ws[WIND_SCALES_AT] = h;
        }
        double s_uv = ws[WIND_S_UV], s_w = ws[WIND_S_W], l_uv = ws[WIND_L_UV], l_w = ws[WIND_L_W];
        const double *n = ws + WIND_NOISE0 + 3 * row;
        row++;
        double T = wc[WINDC_T], sqrt3 = wc[WINDC_SQRT3];
        double a = exp(-T * airspeed / l_uv);
        double u = ws[WIND_U] = a * ws[WIND_U] + sqrt(1.0 - a * a) * s_uv * n[0];
        double v1 = ws[WIND_V1];
        double v1_next = ws[WIND_V1] = a * v1 + n[1];
        double v2 = ws[WIND_V2] = a * ws[WIND_V2] + (1.0 - a) * v1;
        double v = s_uv * lead_lag_gain(a, sqrt3) * (sqrt3 * v1_next + (1.0 - sqrt3) * v2);
        double aw = exp(-T * airspeed / l_w);
        double w1 = ws[WIND_W1];
        double w1_next = ws[WIND_W1] = aw * w1 + n[2];
        double w2 = ws[WIND_W2] = aw * ws[WIND_W2] + (1.0 - aw) * w1;
        double w = s_w * lead_lag_gain(aw, sqrt3) * (sqrt3 * w1_next + (1.0 - sqrt3) * w2);
        double cu = ws[WIND_ALONG_X], su = ws[WIND_ALONG_Y];
        double tx = (u * cu - v * su) * 1000.0, ty = (u * su + v * cu) * 1000.0, tz = w * 1000.0;
        ws[WIND_TURB_X] = tx; ws[WIND_TURB_Y] = ty; ws[WIND_TURB_Z] = tz;
        wx = wx + tx; wy = wy + ty; wz = wz + tz;
        ws[WIND_ROW] = row;
    }
    int count = (int)ws[WIND_N_GUSTS];
    if (count) {
        int kept = 0;
        for (int i = 0; i < count; i++) {
            double *g = ws + WIND_G0 + i * GUST_COUNT;
            double age = time_s - g[GUST_START];
            if (age > g[GUST_DURATION]) continue;  /* blown out: removed, the later ones move up */
            if (age >= 0) {
                double shape = 0.5 * (1.0 - cos(2.0 * M_PI * age / g[GUST_DURATION]));
                double speed = g[GUST_AMPLITUDE] * 1000.0 * shape;
                double from = g[GUST_FROM] * HERO_DEG_TO_RAD;
                double gx = -speed * cos(from), gy = speed * sin(from);
                wx = wx + gx; wy = wy + gy; wz = wz + g[GUST_UP] * 1000.0 * shape;
            }
            if (kept != i) {
                double *to = ws + WIND_G0 + kept * GUST_COUNT;
                for (int k = 0; k < GUST_COUNT; k++) to[k] = g[k];
            }
            kept++;
        }
        ws[WIND_N_GUSTS] = kept;
    }
    air[0] = wx; air[1] = wy; air[2] = wz;
    return NOISE_ROWS - row;
}

int hero_wind_add_gust(double *ws, double start_s, double amplitude_m_s, double duration_s,
                       double from_deg, double up_m_s) {
    int count = (int)ws[WIND_N_GUSTS];
    if (count >= GUSTS) return -1;
    double *g = ws + WIND_G0 + count * GUST_COUNT;
    g[GUST_START] = start_s; g[GUST_AMPLITUDE] = amplitude_m_s; g[GUST_DURATION] = duration_s;
    g[GUST_FROM] = from_deg; g[GUST_UP] = up_m_s;
    ws[WIND_N_GUSTS] = count + 1;
    return 0;
}

void hero_wind_bench(double *ws, const double *wc, double z_mm, double vx, double vy, long n) {
    double air[3];
    for (long k = 0; k < n; k++)
        if (hero_wind_sample(ws, wc, k * wc[WINDC_T], z_mm, vx, vy, air) < 1) ws[WIND_ROW] = 0.0;
}

double hero_hypot(double a, double b) { return hero_py_hypot(a, b); }
