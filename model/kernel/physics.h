/* Shared helpers of the compiled physics (plant.c, law.c, sensors.c, estimator.c, wind.c):
 * each one reproduces a Python operation bit for bit (CPython 3.11 on glibc), as the
 * comment beside it says. Compiled without fast-math and without FMA contraction
 * (model/kernel/build.py), so every + - * / rounds as Python's floats do. */
#pragma once
#include <math.h>
#ifdef __SSE2__
#include <immintrin.h>
#endif
#include "layout.h"

#define HERO_W360 4096.0
#define HERO_HALF_TURN 2048.0
/* model.units.RAD_PER_STEP = 2.0 * math.pi / W360 (folded by the compiler with IEEE rounding) */
#define HERO_RAD_PER_STEP (2.0 * M_PI / 4096.0)
/* math.radians multiplies by pi / 180 */
#define HERO_DEG_TO_RAD (M_PI / 180.0)
/* HERO_VN doubles side by side: GCC's vector extension, whose element-wise IEEE arithmetic rounds each
 * lane as its scalar operation does; as wide as the build's registers (four in an AVX register when
 * build.py enables AVX, else two in an SSE2 one: wider vectors than the registers would go through
 * memory), a mask as wide, and an unaligned load and store */
#ifdef __AVX__
#define HERO_VN 4
#else
#define HERO_VN 2
#endif
typedef double hero_vd __attribute__((vector_size(8 * HERO_VN)));
typedef long long hero_md __attribute__((vector_size(8 * HERO_VN)));
static inline hero_vd hero_vd_load(const double *p) { hero_vd v; __builtin_memcpy(&v, p, sizeof v); return v; }
static inline void hero_vd_store(double *p, hero_vd v) { __builtin_memcpy(p, &v, sizeof v); }
/* lane by lane: a where the mask is set, else b */
static inline hero_vd hero_vd_select(hero_md m, hero_vd a, hero_vd b) {
    return (hero_vd)((m & (hero_md)a) | (~m & (hero_md)b));
}
/* the lanes of a mask that are set, as the low HERO_VN bits of an int (HERO_LANES: all) */
#define HERO_LANES ((1 << HERO_VN) - 1)
static inline int hero_md_lanes(hero_md m) {
#if defined(__AVX__)
    return _mm256_movemask_pd((__m256d)m);
#elif defined(__SSE2__)
    return _mm_movemask_pd((__m128d)m);
#else
    int lanes = 0;
    for (int i = 0; i < HERO_VN; i++) lanes |= (int)(m[i] & 1) << i;
    return lanes;
#endif
}
/* two doubles side by side (an SSE2 register, whatever the build's width), loaded and stored unaligned */
typedef double hero_v2d __attribute__((vector_size(16)));
static inline hero_v2d hero_v2d_load(const double *p) { hero_v2d v; __builtin_memcpy(&v, p, sizeof v); return v; }
static inline void hero_v2d_store(double *p, hero_v2d v) { __builtin_memcpy(p, &v, sizeof v); }

/* the states the control law's K(0) has room for (law_layout.MAX_STATES): law.c, pack.c */
#define HERO_LAW_MAX_STATES (LAWC_SCOL0 - LAWC_SK0)

/* returned by a function that needs more normal deviates than its block holds: nothing was changed */
#define HERO_NEED_NOISE (-1)

/* model.units.normalize_steps: math.fmod, then one turn added or taken away */
static inline double hero_normalize_steps(double steps) {
    double w = fmod(steps, HERO_W360);
    if (w > HERO_HALF_TURN) w -= HERO_W360;
    else if (w <= -HERO_HALF_TURN) w += HERO_W360;
    return w;
}

/* math.remainder(x, W360), which is exact: x itself when |x| <= W360 / 2 (a tie goes to the even
 * multiple of W360, 0, so +-W360 / 2 stay as they are), else libm's remainder (NaN fails the test) */
static inline double hero_remainder_turn(double x) {
    return fabs(x) <= HERO_HALF_TURN ? x : remainder(x, HERO_W360);
}

/* model.units.sincos_steps: *s = sin and *c = cos of the angle b in steps, the Python's operations in
 * its order (the constants SINCOS_* are model.units', through layout.h). b = 1024 q + r exactly, q the
 * nearest integer to b / 1024 (rounded by adding and taking away SINCOS_ROUND; q mod 4 is in the low
 * bits of the sum), |r| <= 512; the polynomials of a = r * RAD_PER_STEP, |a| <= pi/4; q mod 4 picks and
 * negates them. |b| > SINCOS_HUGE is reduced by fmod first (exact; an infinity becomes NaN), NaN gives
 * NaN. hero_sincos_steps_vd does the same lane by lane. */
#define HERO_QUARTER_TURN (HERO_W360 / 4.0)
/* the reduction and the polynomials, of a double or lane by lane of a hero_vd (T: its type): t the
 * rounding sum, s and c the sine and cosine of a before q mod 4 picks them */
#define HERO_SINCOS_CORE(T, b, t, s, c) do {                                                               \
        (t) = (b) * (1.0 / HERO_QUARTER_TURN) + SINCOS_ROUND;                                               \
        T q_ = (t) - SINCOS_ROUND, r_ = (b) - q_ * HERO_QUARTER_TURN, a_ = r_ * HERO_RAD_PER_STEP, z_ = a_ * a_; \
        (s) = a_ + a_ * z_ * (SINCOS_S0 + z_ * (SINCOS_S1 + z_ * (SINCOS_S2 + z_ * (SINCOS_S3                 \
              + z_ * (SINCOS_S4 + z_ * SINCOS_S5)))));                                                      \
        (c) = 1.0 - 0.5 * z_ + z_ * z_ * (SINCOS_C0 + z_ * (SINCOS_C1 + z_ * (SINCOS_C2 + z_ * (SINCOS_C3    \
              + z_ * (SINCOS_C4 + z_ * SINCOS_C5)))));                                                      \
    } while (0)
static inline void hero_sincos_steps(double b, double *s, double *c) {
    if (fabs(b) > SINCOS_HUGE) b = fmod(b, HERO_W360);
    double t, sa, ca;
    HERO_SINCOS_CORE(double, b, t, sa, ca);
    long long k;
    __builtin_memcpy(&k, &t, sizeof k);
    switch (k & 3) {
    case 0: *s = sa; *c = ca; break;
    case 1: *s = ca; *c = -sa; break;
    case 2: *s = -sa; *c = -ca; break;
    default: *s = -ca; *c = sa; break;
    }
}
static inline void hero_sincos_steps_vd(hero_vd b, hero_vd *s, hero_vd *c) {
    const hero_md magnitude = (hero_md){0} + 0x7fffffffffffffffLL;
    hero_md huge = (hero_vd)((hero_md)b & magnitude) > SINCOS_HUGE;
    if (hero_md_lanes(huge))
        for (int i = 0; i < HERO_VN; i++)
            if (huge[i]) b[i] = fmod(b[i], HERO_W360);
    hero_vd t, sa, ca;
    HERO_SINCOS_CORE(hero_vd, b, t, sa, ca);
    hero_md k = (hero_md)t, odd = -(k & 1);
    *s = (hero_vd)((hero_md)hero_vd_select(odd, ca, sa) ^ ((k & 2) << 62));
    *c = (hero_vd)((hero_md)hero_vd_select(odd, sa, ca) ^ (((k + 1) & 2) << 62));
}

/* model.controller.satura's rounding of a clamped input: int(v + 0.5) if v >= 0 else -int(0.5 - v)
 * (int() truncates; done in integers so a rounded zero is +0.0, as Python's int 0 is) */
static inline double hero_round_half_away(double v) {
    return v >= 0 ? (double)(long long)(v + 0.5) : (double)(-(long long)(0.5 - v));
}
/* the same lane by lane: int(|u| + 0.5) (which is u + 0.5 for u >= 0 and 0.5 - u else, the same
 * operations) with u's sign, + 0.0 making a rounded -0 the +0 that Python's -int(0) is, in 32-bit
 * integers: exact while |u| < 2^30, so any other lane (NaN, or beyond bounds that large) rounds as
 * the scalar does (law.c, pack.c) */
static inline hero_vd hero_vd_round_half_away(hero_vd u) {
    typedef int hero_vi __attribute__((vector_size(4 * HERO_VN)));
    hero_md sign = (hero_md)u & (hero_md)(-(hero_vd){0.0});  /* u's sign bits (-0.0: the sign bit alone) */
    hero_vd mag = (hero_vd)((hero_md)u ^ sign);               /* |u| */
    hero_vd whole = __builtin_convertvector(__builtin_convertvector(mag + 0.5, hero_vi), hero_vd);
    hero_vd o = (hero_vd)((hero_md)whole | sign) + 0.0;
    int tame = hero_md_lanes(mag < 1073741824.0);
    if (tame != HERO_LANES)
        for (int i = 0; i < HERO_VN; i++)
            if (!(tame >> i & 1)) o[i] = hero_round_half_away(u[i]);
    return o;
}

/* Python's min(a, b) and max(a, b) of two floats: the first unless the second is strictly smaller / larger */
static inline double hero_py_min(double a, double b) { return b < a ? b : a; }
static inline double hero_py_max(double a, double b) { return b > a ? b : a; }

/* math.hypot(a, b) of CPython 3.10/3.11 (Modules/mathmodule.c vector_norm): scaling by a power
 * of two, Veltkamp splitting into exact squares, three compensated accumulators and one
 * correction step of the square root. libm's hypot differs from it in the last bit. */
static inline double hero_py_hypot(double a, double b) {
    const double T27 = 134217729.0; /* 2**27 + 1 */
    double v[2] = {fabs(a), fabs(b)};
    double mx = 0.0;
    if (v[0] > mx) mx = v[0];
    if (v[1] > mx) mx = v[1];
    if (isinf(mx)) return mx;
    if (isnan(a) || isnan(b)) return NAN;
    if (mx == 0.0) return mx;
    int max_e;
    frexp(mx, &max_e);
    if (max_e < -1023) { /* subnormal: CPython divides by DBL_MIN and recurses */
        return 2.2250738585072014e-308 * hero_py_hypot(v[0] / 2.2250738585072014e-308,
                                                       v[1] / 2.2250738585072014e-308);
    }
    double scale = ldexp(1.0, -max_e);
    double csum = 1.0, frac1 = 0.0, frac2 = 0.0, frac3 = 0.0, x, t, hi, lo, old;
    for (int i = 0; i < 2; i++) {
        x = v[i] * scale;
        t = x * T27;
        hi = t - (t - x);
        lo = x - hi;
        x = hi * hi;
        old = csum;
        csum += x;
        frac1 += (old - csum) + x;
        x = 2.0 * hi * lo;
        old = csum;
        csum += x;
        frac2 += (old - csum) + x;
        frac3 += lo * lo;
    }
    double h = sqrt(csum - 1.0 + (frac1 + frac2 + frac3));
    x = h;
    t = x * T27;
    hi = t - (t - x);
    lo = x - hi;
    x = -hi * hi;
    old = csum;
    csum += x;
    frac1 += (old - csum) + x;
    x = -2.0 * hi * lo;
    old = csum;
    csum += x;
    frac2 += (old - csum) + x;
    x = -lo * lo;
    old = csum;
    csum += x;
    frac3 += (old - csum) + x;
    x = csum - 1.0 + (frac1 + frac2 + frac3);
    return (h + x / (2.0 * h)) / scale;
}

/* the plant (plant.c); the estimator steps its on-board copy with it */
void hero_plant_step(double *s, const double *c, const double *u);
/* the sensors (sensors.c); the estimator reads them with it */
int hero_sensors_measure(double *ss, const double *sc, const double *plant);
