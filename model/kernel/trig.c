/* physics.h's sines and cosines of angles in steps (model.units.sincos_steps) over arrays, for the
 * tests and the benches:
 *
 *   void hero_sincos_steps_array(const double *b, double *s, double *c, long n);
 *       s[i], c[i] = hero_sincos_steps(b[i]) for i < n, one by one;
 *   void hero_sincos_steps_lanes(const double *b, double *s, double *c, long n);
 *       the same by hero_sincos_steps_vd, HERO_VN at a time (the last vector padded with zeros).
 */
#include "physics.h"

void hero_sincos_steps_array(const double *b, double *s, double *c, long n) {
    for (long i = 0; i < n; i++) hero_sincos_steps(b[i], s + i, c + i);
}

void hero_sincos_steps_lanes(const double *b, double *s, double *c, long n) {
    long i = 0;
    hero_vd vs, vc;
    for (; i + HERO_VN <= n; i += HERO_VN) {
        hero_sincos_steps_vd(hero_vd_load(b + i), &vs, &vc);
        hero_vd_store(s + i, vs);
        hero_vd_store(c + i, vc);
    }
    if (i < n) {
        double pb[HERO_VN] = {0}, ps[HERO_VN], pc[HERO_VN];
        for (long k = i; k < n; k++) pb[k - i] = b[k];
        hero_sincos_steps_vd(hero_vd_load(pb), &vs, &vc);
        hero_vd_store(ps, vs);
        hero_vd_store(pc, vc);
        for (long k = i; k < n; k++) { s[k] = ps[k - i]; c[k] = pc[k - i]; }
    }
}
