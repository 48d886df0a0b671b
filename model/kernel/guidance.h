/* The compiled two-phase guidance (guidance.c): a line-by-line port of model/guidance.py.
 *
 * g: one guidance's state, hero_guidance_size(piece_capacity) doubles (layout GD, then its
 * rings: see guidance_layout.py); gs: its settings (layout GS, const); state: the vehicle's
 * 11-value x (STATE_NAMES order; x, y, z and Bz are read). Reentrant, no globals, no
 * allocation: a batch calls these on rows of one array. None (a heading, an acceptance
 * radius) is NaN. The orders that add legs return 0, or -- changing nothing -- the piece
 * capacity they would need.
 */
#pragma once

/* Doubles in a state with rings of piece_capacity pieces (and piece_capacity + 1 vertices). */
int hero_guidance_size(int piece_capacity);
/* TwoPhaseGuidance.__init__ (idle, speed 1000 mm/s); 1 when piece_capacity < 1, else 0. */
int hero_guidance_init(double *g, const double *gs, int piece_capacity);
void hero_guidance_idle(double *g);
void hero_guidance_hold(double *g, const double *gs, const double *state);
void hero_guidance_vertical(double *g, const double *gs, const double *state, double z_mm);
/* ahead: n_ahead waypoints of 4 doubles (x, y, z mm, heading steps or NaN). */
int hero_guidance_goto(double *g, const double *gs, const double *state, double x_mm, double y_mm, double z_mm,
                       double heading, double acceptance, int n_ahead, const double *ahead);
int hero_guidance_set_ahead(double *g, const double *gs, int n, const double *ahead);
/* One period: x^h to g[GD_REF0..GD_REF0 + 10], the feedforward inputs to g[GD_FF0..GD_FF0 + 4]. */
void hero_guidance_reference(double *g, const double *gs, const double *state);
/* The same, with the cosine c and the sine s of the yaw state[8] given (physics.h hero_sincos_steps: the LQR's two). */
void hero_guidance_reference_cs(double *g, const double *gs, const double *state, double c, double s);
