/* The two-phase guidance of model/guidance.py (TwoPhaseGuidance, _Axis, _Piece and the
 * module functions), ported line by line: the same operations in the same order, so the
 * results are Python's bit for bit.
 *
 * State: one flat double array per guidance (layout GD, then the ring of path pieces, GDP,
 * then the ring of plan vertices, GDV: see guidance_layout.py); settings: one const array
 * (GS). No globals, no allocation: every function works on the arrays it is given, so a
 * batch calls them per vehicle on rows of one big array.
 *
 * Python -> C: None (a heading, an acceptance radius) is NaN; min(a, b) is "b < a ? b : a"
 * and max(a, b) "b > a ? b : a" (Python keeps the first on ties and with NaN; fmin/fmax do
 * not); truthiness of a float is "!= 0" (NaN is true in both); math.remainder is C's
 * remainder (both exact); math.hypot is CPython's own algorithm (hero_py_hypot of physics.h: libm's
 * hypot differs in the last bit for about 1 argument pair in 500); x ** 2 is libm's pow, as
 * CPython calls it (py_square).
 *
 * Capacity: the orders that add legs (goto, set_ahead) first count the pieces and vertices
 * they may add (one piece for goto's own leg, two -- an arc and a line -- for each new
 * waypoint ahead, one vertex each) and, when the rings are too small, change nothing and
 * return the piece capacity they would need (> 0); 0 is success.
 */
#include <math.h>
#include "guidance.h"
#include "physics.h" /* Python's min, max and math.hypot, shared with the physics */
#include "layout.h"
#include "pack.h" /* the four guidances side by side, at the end */

_Static_assert(GD_Z_V == GD_Z_P + GDA_V && GD_Z_A == GD_Z_P + GDA_A && GD_Z_GOAL == GD_Z_P + GDA_GOAL,
               "the altitude axis is GDA-shaped");
_Static_assert(GD_YAW_V == GD_YAW_P + GDA_V && GD_YAW_A == GD_YAW_P + GDA_A &&
               GD_YAW_GOAL == GD_YAW_P + GDA_GOAL, "the yaw axis is GDA-shaped");
_Static_assert(GDF_Y == GDF_X + 1 && GDF_VX == GDF_X + 2 && GDF_VY == GDF_X + 3 && GDF_AX == GDF_X + 4 &&
               GDF_AY == GDF_X + 5 && GDF_QX == GDF_X + 6 && GDF_QY == GDF_X + 7 && GDF_YAW == GDF_X + 8 &&
               GDF_YAW_V == GDF_X + 9, "a smoothing stage: the path's x, y, vx, vy, ax, ay, qx, qy, the yaw and its rate");

/* REFERENCE_STAGES, as the layout sized the stages (GD_SMOOTH0 up to GD_FF0: see guidance_layout.py) */
enum { STAGES = (GD_FF0 - GD_SMOOTH0) / GDF_COUNT };
_Static_assert(STAGES >= 1 && (GD_FF0 - GD_SMOOTH0) % GDF_COUNT == 0, "whole smoothing stages up to GD_FF0");

/* -- Python's arithmetic ------------------------------------------------------------------ */


/* x ** 2 as CPython's float_pow computes it: libm's pow, which is not always x * x (glibc's
 * differs in the last bit for about 1 argument in 1200); the volatile exponent keeps the
 * compiler from turning it into x * x. */
static double py_square(double x) {
    volatile double two = 2.0;
    return pow(x, two);
}

/* Python's "dx ** 2 + dy ** 2 > r ** 2". pow(x, 2) is within an ulp of x * x, so the products
 * decide unless the two sides are within 1e-12 of each other; only then is pow called. */
static int beyond(double dx, double dy, double r) {
    double d = dx * dx + dy * dy, l = r * r;
    if (d > l * (1.0 + 1e-12)) return 1;
    if (d < l * (1.0 - 1e-12)) return 0;
    return py_square(dx) + py_square(dy) > py_square(r);
}

/* -- the module functions ----------------------------------------------------------------- */

static double speed_command(double error, double v_max, double brake, const double *gs) {
    double d = fabs(error);
    double v = d / gs[GS_STOP_TAU];
    double b = sqrt(2.0 * brake * d);
    if (b < v) v = b;
    if (v > v_max) v = v_max;
    return error > 0 ? v : -v;
}

static inline void track(double v, double a, double v_cmd, double accel, double jerk, double T,
                  double *v_out, double *a_out) {
    double ev = v_cmd - v;
    double d = fabs(ev);
    if (d == 0.0 && a == 0.0) {
        *v_out = v;
        *a_out = 0.0;
        return;
    }
    double half = 0.5 * T;
    double a_des = jerk * (sqrt(half * half + 2.0 * d / jerk) - half);
    if (a_des > d / T) a_des = d / T;
    if (a_des > accel) a_des = accel;
    if (ev < 0) a_des = -a_des;
    double da = jerk * T;
    if (a_des > a + da) a += da;
    else if (a_des < a - da) a -= da;
    else a = a_des;
    *v_out = v + a * T;
    *a_out = a;
}

static double ramp_lead(double v, double a, double brake, double jerk) {
    double forward = v >= 0 ? a : -a;
    return fabs(v) * ((forward > 0 ? forward : 0.0) + brake) / jerk;
}

static double stopping_distance(double v, double brake, const double *gs) {
    v = fabs(v);
    return hero_py_max(v * v / (2.0 * brake), v * gs[GS_STOP_TAU]);
}

/* -- _Axis (ax: GDA-shaped) ---------------------------------------------------------------- */

static void axis_reset(double *ax, double p) {
    ax[GDA_P] = p;
    ax[GDA_V] = 0.0;
    ax[GDA_A] = 0.0;
    ax[GDA_GOAL] = p;
}

static double axis_stop_goal(const double *ax, double brake, const double *gs) {
    return ax[GDA_V] != 0 ? ax[GDA_P] + copysign(stopping_distance(ax[GDA_V], brake, gs), ax[GDA_V]) : ax[GDA_P];
}

static void axis_step(double *ax, double error, double v_up, double v_down, double accel, double jerk,
                      double T, int hold, const double *gs) {
    if (error == 0.0 && ax[GDA_V] == 0.0 && ax[GDA_A] == 0.0) return;
    double brake = gs[GS_BRAKE_FRACTION] * accel;
    double lead = ramp_lead(ax[GDA_V], ax[GDA_A], brake, jerk);
    double gap = error > lead ? error - lead : error < -lead ? error + lead : 0.0;
    double v_cmd = hold ? 0.0 : speed_command(gap, error > 0 ? v_up : v_down, brake, gs);
    if (v_cmd == 0.0 && !hold && error != 0)
        v_cmd = 0.5 * speed_command(error, error > 0 ? v_up : v_down, brake, gs);
    double v, a;
    track(ax[GDA_V], ax[GDA_A], v_cmd, accel, jerk, T, &v, &a);
    double step = v * T;
    if (fabs(error) < gs[GS_SNAP] * 1e-3 + fabs(step) && (error > 0) == (step > 0) && fabs(v) < gs[GS_SNAP]) {
        ax[GDA_P] += error;
        ax[GDA_V] = ax[GDA_A] = 0.0;
        return;
    }
    ax[GDA_P] += step;
    ax[GDA_V] = v;
    ax[GDA_A] = a;
}

/* -- the rings ---------------------------------------------------------------------------- */

static inline int piece_len(const double *g) { return (int)g[GD_PIECE_LEN]; }
static inline int plan_len(const double *g) { return (int)g[GD_PLAN_LEN]; }

/* The slot of the k-th entry (0 <= k < capacity) of a ring whose first is at head. */
static inline int slot(int head, int k, int cap) {
    int i = head + k;
    return i >= cap ? i - cap : i;
}

/* The k-th piece from the front (k = -1: the last). */
static inline double *piece_at(double *g, int k) {
    if (k < 0) k += piece_len(g);
    return g + GD_COUNT + slot((int)g[GD_PIECE_HEAD], k, (int)g[GD_PIECE_CAP]) * GDP_COUNT;
}

static inline double *plan_at(double *g, int k) {
    if (k < 0) k += plan_len(g);
    return g + GD_COUNT + (int)g[GD_PIECE_CAP] * GDP_COUNT
             + slot((int)g[GD_PLAN_HEAD], k, (int)g[GD_PLAN_CAP]) * GDV_COUNT;
}

static void pieces_clear(double *g) { g[GD_PIECE_HEAD] = g[GD_PIECE_LEN] = 0.0; }
static void plan_clear(double *g) { g[GD_PLAN_HEAD] = g[GD_PLAN_LEN] = 0.0; }

static void pieces_popleft(double *g) {
    g[GD_PIECE_HEAD] = slot((int)g[GD_PIECE_HEAD], 1, (int)g[GD_PIECE_CAP]);
    g[GD_PIECE_LEN] -= 1.0;
}

static void plan_popleft(double *g) {
    g[GD_PLAN_HEAD] = slot((int)g[GD_PLAN_HEAD], 1, (int)g[GD_PLAN_CAP]);
    g[GD_PLAN_LEN] -= 1.0;
}

/* _Piece(x0, y0, ux, uy, length, vid, z_goal, heading, stop_before), appended to the path. */
static double *piece_append(double *g, double x0, double y0, double ux, double uy, double length, double vid,
                            double z_goal, double heading, int stop_before) {
    g[GD_PIECE_LEN] += 1.0;
    double *p = piece_at(g, -1);
    p[GDP_X0] = x0;
    p[GDP_Y0] = y0;
    p[GDP_UX] = ux;
    p[GDP_UY] = uy;
    p[GDP_LENGTH] = length;
    p[GDP_VID] = vid;
    p[GDP_Z_GOAL] = z_goal;
    p[GDP_HEADING] = heading;
    p[GDP_STOP_BEFORE] = stop_before ? 1.0 : 0.0;
    p[GDP_RADIUS] = 0.0;
    p[GDP_CX] = p[GDP_CY] = p[GDP_ANG0] = 0.0;
    p[GDP_TURN] = 0.0;
    p[GDP_VLIM] = INFINITY;
    p[GDP_VE] = -1.0;  /* not planned yet */
    return p;
}

static void plan_append(double *g, double vid, double x, double y, double z, double heading) {
    g[GD_PLAN_LEN] += 1.0;
    double *v = plan_at(g, -1);
    v[GDV_VID] = vid;
    v[GDV_X] = x;
    v[GDV_Y] = y;
    v[GDV_Z] = z;
    v[GDV_HEADING] = heading;
}

/* _Piece.point on an arc (see piece_point) */
static void arc_point(const double *p, double s, double *x, double *y, double *tx, double *ty) {
    double ang = p[GDP_ANG0] + p[GDP_TURN] * s / p[GDP_RADIUS];
    double c = cos(ang), sn = sin(ang);
    *x = p[GDP_CX] + p[GDP_RADIUS] * c;
    *y = p[GDP_CY] + p[GDP_RADIUS] * sn;
    *tx = -p[GDP_TURN] * sn;
    *ty = p[GDP_TURN] * c;
}

/* _Piece.point: (x, y, tangent x, tangent y) at s mm along the piece (a line inline, an arc called). */
static inline void piece_point(const double *p, double s, double *x, double *y, double *tx, double *ty) {
    if (p[GDP_TURN] != 0.0) {
        arc_point(p, s, x, y, tx, ty);
        return;
    }
    *x = p[GDP_X0] + p[GDP_UX] * s;
    *y = p[GDP_Y0] + p[GDP_UY] * s;
    *tx = p[GDP_UX];
    *ty = p[GDP_UY];
}

/* -- planning ----------------------------------------------------------------------------- */

static double new_vid(double *g) {
    g[GD_NEXT_VID] += 1.0;
    return g[GD_NEXT_VID];
}

/* Two headings equal as items of Python tuples are: both None (NaN here) or the same value. */
static inline int same_heading(double a, double b) { return (isnan(a) && isnan(b)) || a == b; }

/* _find: the id of the first plan vertex at the target (and its heading unless None), or -1. */
static double plan_find(double *g, double x, double y, double z, double heading) {
    int n = plan_len(g);
    for (int k = 0; k < n; k++) {
        const double *v = plan_at(g, k);
        if (v[GDV_X] == x && v[GDV_Y] == y && v[GDV_Z] == z && (isnan(heading) || v[GDV_HEADING] == heading))
            return v[GDV_VID];
    }
    return -1.0;
}

/* ids.index(vid): the position of a vertex in the plan, or -1. */
static int plan_index(double *g, double vid) {
    int n = plan_len(g);
    for (int k = 0; k < n; k++)
        if (plan_at(g, k)[GDV_VID] == vid) return k;
    return -1;
}

static double plan_heading(double *g, double vid) {
    int n = plan_len(g);
    for (int k = 0; k < n; k++) {
        const double *v = plan_at(g, k);
        if (v[GDV_VID] == vid) return isnan(v[GDV_HEADING]) ? g[GD_YAW_GOAL] : v[GDV_HEADING];
    }
    return g[GD_YAW_GOAL];
}

static void path_end(double *g, double *x, double *y, double *tx, double *ty) {
    if (piece_len(g) == 0) {
        *x = g[GD_RX];
        *y = g[GD_RY];
        *tx = *ty = 0.0;
        return;
    }
    const double *last = piece_at(g, -1);
    piece_point(last, last[GDP_LENGTH], x, y, tx, ty);
}

/* _replan: the braking curve, backwards from the end of the path. */
static void replan(double *g, const double *gs) {
    const int changed = 3;
    double brake = gs[GS_BRAKE_FRACTION] * gs[GS_ACCEL];
    double ve_next = 0.0;
    int n = piece_len(g);
    for (int k = 0; k < n; k++) {
        double *piece = piece_at(g, n - 1 - k);
        double ve = piece[GDP_STOP_BEFORE] != 0 ? 0.0 : hero_py_min(
            piece[GDP_VLIM],
            speed_command(stopping_distance(ve_next, brake, gs) + piece[GDP_LENGTH], INFINITY, brake, gs));
        if (k >= changed && ve == piece[GDP_VE]) break;
        piece[GDP_VE] = ve_next = ve;
    }
}

/* _append: a leg to w = (x, y, z, heading); through: the path may round the corner where it starts. */
static void append_leg(double *g, const double *gs, const double *w, int through) {
    double x0, y0, tx, ty;
    path_end(g, &x0, &y0, &tx, &ty);
    double dx = w[0] - x0, dy = w[1] - y0;
    double seg = hero_py_hypot(dx, dy);
    double vid = new_vid(g);
    plan_append(g, vid, w[0], w[1], w[2], w[3]);
    double heading = w[3];
    if (seg < 1e-9) {  /* a waypoint straight above or below: a leg of no length */
        double ux = 1.0, uy = 0.0;
        if (tx != 0 || ty != 0) {
            ux = tx;
            uy = ty;
        }
        double *piece = piece_append(g, x0, y0, ux, uy, 0.0, vid, w[2], heading, 1);
        piece[GDP_VLIM] = 0.0;
        replan(g, gs);
        return;
    }
    double ux = dx / seg, uy = dy / seg;
    enum { CORNER_NONE, CORNER_STRAIGHT, CORNER_ARC } corner = CORNER_NONE;
    double tangent = 0.0, radius = 0.0, turn = 0.0, theta = 0.0;
    if (through && piece_len(g) > 0 && (tx != 0 || ty != 0)) {
        const double *last = piece_at(g, -1);
        double cross = tx * uy - ty * ux;
        double dot = hero_py_max(-1.0, hero_py_min(1.0, tx * ux + ty * uy));
        double th = atan2(fabs(cross), dot);
        if (th < 1e-6) {
            corner = CORNER_STRAIGHT;
        } else if (last[GDP_TURN] == 0.0) {
            double half = tan(0.5 * th);
            double radius_dev = gs[GS_CORNER_DEVIATION] / (1.0 / cos(0.5 * th) - 1.0);
            double available = last[GDP_LENGTH] - (piece_len(g) == 1 ? g[GD_S] : 0.0);
            double t = hero_py_min(hero_py_min(radius_dev * half, 0.5 * seg), available);
            if (available <= gs[GS_ARC_LEG_FRACTION] * seg) t = hero_py_min(radius_dev * half, available);
            if (t > 1e-3) {
                corner = CORNER_ARC;
                tangent = t;
                radius = t / half;
                turn = copysign(1.0, cross);
                theta = th;
            }
        }
    }
    int stop_before;
    double start_x, start_y, length;
    if (corner == CORNER_NONE) {
        stop_before = 1;
        start_x = x0, start_y = y0, length = seg;
    } else if (corner == CORNER_STRAIGHT) {
        stop_before = 0;
        start_x = x0, start_y = y0, length = seg;
    } else {
        stop_before = 0;
        double *last = piece_at(g, -1);
        last[GDP_LENGTH] -= tangent;
        double ax, ay, atx, aty;
        piece_point(last, last[GDP_LENGTH], &ax, &ay, &atx, &aty);
        /* the centre is on the inside of the turn, a radius from the tangent point */
        double cx = ax - turn * ty * radius, cy = ay + turn * tx * radius;
        double *arc = piece_append(g, ax, ay, tx, ty, radius * theta, vid, w[2], heading, 0);
        arc[GDP_RADIUS] = radius;
        arc[GDP_CX] = cx;
        arc[GDP_CY] = cy;
        arc[GDP_TURN] = turn;
        arc[GDP_ANG0] = atan2(ay - cy, ax - cx);
        arc[GDP_VLIM] = sqrt(gs[GS_LATERAL_ACCEL] * radius);
        start_x = x0 + ux * tangent, start_y = y0 + uy * tangent, length = seg - tangent;
    }
    double *line = piece_append(g, start_x, start_y, ux, uy, length, vid, w[2], heading, stop_before);
    line[GDP_VLIM] = INFINITY;
    replan(g, gs);
}

/* How many of the n waypoints ahead (4 doubles each) set_ahead would append after the plan's
 * vertex at position k: the chain must continue what is planned after it, else none. */
static int ahead_new(double *g, int k, int n, const double *ahead) {
    int planned = plan_len(g) - k - 1;
    if (n < planned) return 0;
    for (int i = 0; i < planned; i++) {
        const double *v = plan_at(g, k + 1 + i), *w = ahead + 4 * i;
        if (!(v[GDV_X] == w[0] && v[GDV_Y] == w[1] && v[GDV_Z] == w[2] && same_heading(v[GDV_HEADING], w[3])))
            return 0;
    }
    return n - planned;
}

/* 0 when the rings hold `pieces` pieces and `vertices` vertices, else the piece capacity needed. */
static int room(const double *g, int pieces, int vertices) {
    if (pieces <= (int)g[GD_PIECE_CAP] && vertices <= (int)g[GD_PLAN_CAP]) return 0;
    return pieces > vertices - 1 ? pieces : vertices - 1;
}

/* -- orders ------------------------------------------------------------------------------- */

/* The k-th stage of the reference's smoothing (GDF-shaped). */
static inline double *stage_at(double *g, int k) { return g + GD_SMOOTH0 + k * GDF_COUNT; }

static void start_from(double *g, const double *state) {
    if (g[GD_MODE] == GDM_IDLE) {  /* the first order too: guidance starts idle */
        g[GD_WAITING] = 0.0;
        g[GD_RX] = state[0];
        g[GD_RY] = state[1];
        g[GD_RVX] = g[GD_RVY] = g[GD_V] = g[GD_A] = 0.0;
        for (int k = 0; k < STAGES; k++) {
            double *f = stage_at(g, k);
            f[GDF_X] = state[0];
            f[GDF_Y] = state[1];
            f[GDF_VX] = f[GDF_VY] = f[GDF_AX] = f[GDF_AY] = f[GDF_QX] = f[GDF_QY] = 0.0;
        }
        g[GD_DQX] = g[GD_DQY] = 0.0;
        for (int k = 0; k < STAGES; k++) {
            double *f = stage_at(g, k);
            f[GDF_YAW] = state[8];
            f[GDF_YAW_V] = 0.0;
        }
        g[GD_SETTLED] = 1.0;
        axis_reset(g + GD_Z_P, state[2]);
        axis_reset(g + GD_YAW_P, state[8]);
        pieces_clear(g);
        plan_clear(g);
        g[GD_S] = 0.0;
    }
}

static void stop_horizontally(double *g, const double *gs) {
    pieces_clear(g);
    plan_clear(g);
    g[GD_S] = 0.0;
    double speed = g[GD_V];
    if (speed > 1e-9) {
        double ux = g[GD_RVX] / speed, uy = g[GD_RVY] / speed;
        double d = stopping_distance(speed, gs[GS_BRAKE_FRACTION] * gs[GS_ACCEL], gs);
        double vid = new_vid(g);
        piece_append(g, g[GD_RX], g[GD_RY], ux, uy, d, vid, g[GD_Z_GOAL], NAN, 0);
        plan_append(g, vid, g[GD_RX] + ux * d, g[GD_RY] + uy * d, g[GD_Z_GOAL], NAN);
        replan(g, gs);
    } else {
        g[GD_V] = g[GD_A] = 0.0;
    }
}

static void stop_end(double *g, double *x, double *y) {
    if (piece_len(g) > 0) {
        const double *last = piece_at(g, -1);
        double tx, ty;
        piece_point(last, last[GDP_LENGTH], x, y, &tx, &ty);
    } else {
        *x = g[GD_RX];
        *y = g[GD_RY];
    }
}

/* Length of a state array with rings for piece_capacity pieces (and piece_capacity + 1 vertices). */
int hero_guidance_size(int piece_capacity) {
    return GD_COUNT + piece_capacity * GDP_COUNT + (piece_capacity + 1) * GDV_COUNT;
}

/* TwoPhaseGuidance.__init__: g must hold hero_guidance_size(piece_capacity) doubles.
 * Returns 0, or 1 when piece_capacity < 1 (a stop needs one piece). */
int hero_guidance_init(double *g, const double *gs, int piece_capacity) {
    if (piece_capacity < 1) return 1;
    for (int k = 0; k < hero_guidance_size(piece_capacity); k++) g[k] = 0.0;
    g[GD_MODE] = GDM_IDLE;
    g[GD_PHASE] = 0.0;
    g[GD_ARRIVED] = 0.0;
    g[GD_SPEED] = 1000.0;
    g[GD_TARGET_X] = g[GD_TARGET_Y] = g[GD_TARGET_Z] = g[GD_TARGET_HEADING] = 0.0;
    g[GD_ACCEPTANCE] = NAN;
    axis_reset(g + GD_Z_P, 0.0);
    axis_reset(g + GD_YAW_P, 0.0);
    g[GD_NEXT_VID] = 0.0;
    g[GD_TARGET_VID] = g[GD_LEG_VID] = -1.0;
    g[GD_SETTLED] = 1.0;  /* the stages are zero: the reference flown at rest on the path's point */
    for (int k = 0; k < 5; k++) g[GD_FF0 + k] = gs[GS_U_HOVER0 + k];
    g[GD_PIECE_CAP] = piece_capacity;
    g[GD_PLAN_CAP] = piece_capacity + 1;
    return 0;
}

void hero_guidance_idle(double *g) {
    g[GD_MODE] = GDM_IDLE;
    g[GD_PHASE] = 0.0;
    g[GD_ARRIVED] = 0.0;
    g[GD_BX] = g[GD_BY] = 0.0;
}

/* hold(state): come to a smooth stop and hover there. state: the 11-value x. */
void hero_guidance_hold(double *g, const double *gs, const double *state) {
    int finishing_climb = g[GD_MODE] == GDM_VERTICAL && g[GD_ARRIVED] != 0;
    start_from(g, state);
    g[GD_WAITING] = 0.0;
    stop_horizontally(g, gs);
    double brake = gs[GS_BRAKE_FRACTION] * gs[GS_VERTICAL_ACCEL];
    if (!finishing_climb) g[GD_Z_GOAL] = axis_stop_goal(g + GD_Z_P, brake, gs);
    g[GD_YAW_GOAL] = axis_stop_goal(g + GD_YAW_P, gs[GS_BRAKE_FRACTION] * gs[GS_YAW_ACCEL], gs);
    double ex, ey;
    stop_end(g, &ex, &ey);
    g[GD_TARGET_X] = ex;
    g[GD_TARGET_Y] = ey;
    g[GD_TARGET_Z] = g[GD_Z_GOAL];
    g[GD_TARGET_HEADING] = g[GD_YAW_GOAL];
    g[GD_MODE] = GDM_HOLD;
    g[GD_PHASE] = 0.0;
    g[GD_ARRIVED] = 1.0;
}

/* vertical(state, z_mm): climb or descend over the point where the horizontal reference stops. */
void hero_guidance_vertical(double *g, const double *gs, const double *state, double z_mm) {
    start_from(g, state);
    g[GD_WAITING] = 0.0;
    stop_horizontally(g, gs);
    g[GD_Z_GOAL] = z_mm;
    double ex, ey;
    stop_end(g, &ex, &ey);
    g[GD_TARGET_X] = ex;
    g[GD_TARGET_Y] = ey;
    g[GD_TARGET_Z] = z_mm;
    g[GD_TARGET_HEADING] = g[GD_YAW_GOAL];
    g[GD_MODE] = GDM_VERTICAL;
    g[GD_PHASE] = 1.0;
    g[GD_ARRIVED] = 0.0;
}

/* set_ahead(ahead): n waypoints (x, y, z, heading or NaN) after the target. 0, or the piece
 * capacity needed (nothing changed). */
int hero_guidance_set_ahead(double *g, const double *gs, int n, const double *ahead) {
    if (g[GD_MODE] != GDM_GOTO) return 0;
    int k = plan_index(g, g[GD_TARGET_VID]);
    if (k < 0) return 0;
    int fresh = ahead_new(g, k, n, ahead);
    int need = room(g, piece_len(g) + 2 * fresh, plan_len(g) + fresh);
    if (need) return need;
    for (int i = n - fresh; i < n; i++) append_leg(g, gs, ahead + 4 * i, 1);
    return 0;
}

/* goto(state, x, y, z, heading or NaN, acceptance or NaN, ahead): 0, or the piece capacity
 * needed (nothing changed). Its set_ahead(ahead) is the last of it, with what it has counted:
 * the target's place in the plan does not move in between. */
int hero_guidance_goto(double *g, const double *gs, const double *state, double x_mm, double y_mm, double z_mm,
                       double heading, double acceptance, int n_ahead, const double *ahead) {
    /* what the rings must hold, counted on the state as _start_from leaves it */
    int idle = g[GD_MODE] == GDM_IDLE;
    int pieces = idle ? 0 : piece_len(g), vertices = idle ? 0 : plan_len(g);
    double found = g[GD_MODE] == GDM_GOTO ? plan_find(g, x_mm, y_mm, z_mm, heading) : -1.0;
    int fresh = found < 0 ? n_ahead : ahead_new(g, plan_index(g, found), n_ahead, ahead);
    int legs = found < 0 ? 1 : 0;
    int need = room(g, pieces + legs + 2 * fresh, vertices + legs + fresh);
    if (need) return need;
    start_from(g, state);
    double target[4] = {x_mm, y_mm, z_mm, heading};
    if (found < 0) {  /* a leg from where the path in force comes to rest */
        g[GD_WAITING] = 0.0;
        append_leg(g, gs, target, 0);
        found = plan_at(g, -1)[GDV_VID];  /* the last vertex: nothing is planned after it */
    }
    g[GD_TARGET_VID] = found;
    g[GD_TARGET_X] = x_mm;
    g[GD_TARGET_Y] = y_mm;
    g[GD_TARGET_Z] = z_mm;
    g[GD_TARGET_HEADING] = plan_heading(g, found);
    g[GD_ACCEPTANCE] = acceptance;
    g[GD_MODE] = GDM_GOTO;
    g[GD_ARRIVED] = 0.0;
    g[GD_PHASE] = g[GD_WAITING] != 0 ? 1.0 : 2.0;
    for (int i = n_ahead - fresh; i < n_ahead; i++) append_leg(g, gs, ahead + 4 * i, 1);  /* set_ahead */
    return 0;
}

/* -- one step ----------------------------------------------------------------------------- */

static int needs_phase1_now(double *g, const double *gs) {
    const double *piece = piece_at(g, 0);
    return (fabs(piece[GDP_Z_GOAL] - g[GD_Z_P]) > gs[GS_TOLERANCE_Z] ||
            (!isnan(piece[GDP_HEADING]) &&
             fabs(remainder(piece[GDP_HEADING] - g[GD_YAW_P], gs[GS_W360])) > gs[GS_HEADING_TOLERANCE]));
}

static void advance_path(double *g, const double *gs, double x, double y, double T) {
    double *piece = piece_at(g, 0);
    if (g[GD_WAITING] != 0) return;
    if (g[GD_S] == 0.0 && g[GD_V] == 0.0 && piece[GDP_STOP_BEFORE] != 0 && g[GD_SETTLED] == 0)
        return;  /* a stop is a stop: the reference flown comes to rest on it before the next leg */
    if (g[GD_S] == 0.0 && g[GD_V] == 0.0 && piece[GDP_STOP_BEFORE] != 0 && needs_phase1_now(g, gs)) {
        g[GD_WAITING] = 1.0;
        g[GD_PHASE] = 1.0;
        g[GD_Z_GOAL] = piece[GDP_Z_GOAL];
        if (!isnan(piece[GDP_HEADING])) g[GD_YAW_GOAL] = piece[GDP_HEADING];
        return;
    }
    double rem = piece[GDP_LENGTH] - g[GD_S];
    double brake = gs[GS_BRAKE_FRACTION] * gs[GS_ACCEL];
    double v_cmd = hero_py_min(hero_py_min(g[GD_SPEED], gs[GS_CRUISE_SPEED]), piece[GDP_VLIM]);
    int stop_here = piece_len(g) == 1 || piece_at(g, 1)[GDP_STOP_BEFORE] != 0;
    double ahead = stop_here ? rem : stopping_distance(piece_at(g, 1)[GDP_VE], brake, gs) + rem;
    double lead = ramp_lead(g[GD_V], g[GD_A], brake, gs[GS_JERK]);
    if (ahead - lead < stopping_distance(v_cmd, brake, gs)) {  /* else the braking curve is above v_cmd */
        double v_end = speed_command(ahead > lead ? ahead - lead : 0.0, v_cmd, brake, gs);
        if (v_end == 0.0 && ahead > 0.0)  /* crawl the last of it (the lead is only an estimate) */
            v_end = speed_command(ahead, v_cmd, brake, gs) * 0.5;
        if (v_end < v_cmd) v_cmd = v_end;
    }
    const double *flown = stage_at(g, STAGES - 1);
    if (beyond(flown[GDF_X] - x, flown[GDF_Y] - y, gs[GS_MAX_LEAD])) v_cmd = 0.0;
    double v, a;
    track(g[GD_V], g[GD_A], v_cmd, gs[GS_ACCEL], gs[GS_JERK], T, &v, &a);
    if (v <= 0.0) {
        v = 0.0;
        if (a < 0.0) a = 0.0;
    }
    double s = g[GD_S] + v * T;
    if (stop_here && piece[GDP_LENGTH] - s < gs[GS_SNAP] && v * T < 2 * gs[GS_SNAP] + rem)
        s = piece[GDP_LENGTH];  /* at the stop (the last of an exponential approach) */
    while (s >= piece[GDP_LENGTH]) {
        if (piece_len(g) == 1) {  /* the end of the path: rest there */
            s = piece[GDP_LENGTH];
            v = a = 0.0;
            break;
        }
        pieces_popleft(g);
        if (piece_at(g, 0)[GDP_STOP_BEFORE] != 0) {  /* rest, then start the next leg from the stop */
            s = v = a = 0.0;
            piece = piece_at(g, 0);
            break;
        }
        s -= piece[GDP_LENGTH];
        piece = piece_at(g, 0);
    }
    g[GD_S] = s;
    g[GD_V] = v;
    g[GD_A] = a;
    if (v > 0.0) g[GD_SETTLED] = 0.0;
    g[GD_LEG_VID] = piece[GDP_VID];
    /* the plan keeps the vertices from the target on: the flown reference lags the path's point
     * (the smoothing), so the vehicle may reach its target after the point has passed the next */
    double keep = g[GD_MODE] == GDM_GOTO ? hero_py_min(piece[GDP_VID], g[GD_TARGET_VID]) : piece[GDP_VID];
    while (plan_len(g) > 0 && plan_at(g, 0)[GDV_VID] < keep) plan_popleft(g);
}

/* _settle: the path's point at rest: put the reference flown on it once every stage is within
 * SNAP (mm, mm/s, mm/s^2) of it, and the yaw flown on the yaw axis once within SNAP steps (and
 * steps/s) of it at rest. */
static void settle(double *g, const double *gs, const double *yx) {
    double snap = gs[GS_SNAP];
    double target[8] = {g[GD_RX], g[GD_RY], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0};  /* X .. QY */
    if (g[GD_SETTLED] == 0) {
        int all = 1;
        for (int k = 0; k < STAGES && all; k++) {
            const double *f = stage_at(g, k);
            for (int i = 0; i < 8 && all; i++) all = fabs(f[GDF_X + i] - target[i]) < snap;
        }
        if (all) {
            for (int k = 0; k < STAGES; k++)
                for (int i = 0; i < 8; i++) stage_at(g, k)[GDF_X + i] = target[i];
            g[GD_SETTLED] = 1.0;
        }
    }
    if (yx[GDA_V] == 0.0 && yx[GDA_A] == 0.0 && yx[GDA_P] == yx[GDA_GOAL]) {
        const double *last = stage_at(g, STAGES - 1);
        if (last[GDF_YAW] != yx[GDA_P]) {
            int all = 1;
            for (int k = 0; k < STAGES && all; k++) {
                const double *f = stage_at(g, k);
                all = fabs(remainder(f[GDF_YAW] - yx[GDA_P], gs[GS_W360])) < snap && fabs(f[GDF_YAW_V]) < snap;
            }
            if (all)
                for (int k = 0; k < STAGES; k++) {
                    double *f = stage_at(g, k);
                    f[GDF_YAW] = yx[GDA_P];
                    f[GDF_YAW_V] = 0.0;
                }
        }
    }
}

/* The reference flown: `in` (GDF-shaped: the path's point, velocity and acceleration -- along it,
 * centripetal, against the drag --, the centripetal share apart, the yaw and its rate) low-passed
 * through the STAGES stages alike, each stage f <- f + w * (in - f) of the stage before (Python's
 * two loops over _smooth and _yaw_smooth, fused: the channels are independent). The yaw goes the
 * short way round, kept in (-W360/2, W360/2]: "d > W360 / 2 or d <= -W360 / 2" is |d| > W360 / 2 (at
 * d = -W360 / 2 remainder returns d, NaN fails both). Vectorised across a stage's channels (each
 * lane its own scalar operation: the same bits), the yaw and its rate a pair, while no stage needs
 * remainder: untested when yaw_in_reach says none does, else tested stage by stage; from the stage
 * that does, its yaw goes the scalar way with remainder, the rest as before. */
static inline void smooth_path(double *f, hero_vd *v, double w) {
    for (int q = 0; q < 8 / HERO_VN; q++) {  /* X .. QY, HERO_VN at a time */
        hero_vd fq = hero_vd_load(f + GDF_X + HERO_VN * q);
        v[q] = fq + w * (v[q] - fq);
        hero_vd_store(f + GDF_X + HERO_VN * q, v[q]);
    }
}

/* 1 when no stage's yaw will need remainder this step (a sufficient test, cheaper than the STAGES
 * tests), else 0. It holds when the yaw coming in and the stages' yaws lie within [lo, hi] with
 * -W360/2 <= lo, hi <= W360/2 and hi - lo <= W360/2, and 0 <= w <= 1 - 2^-52: each stage's
 * p = fy + w * (yaw - fy) then lies between fy and yaw (rounding is monotone, and w * (1 + 2^-53)^2
 * <= 1 keeps the rounded w * d within yaw - fy), so every yaw passed on stays within [lo, hi],
 * |p| <= W360/2 and |d| <= hi - lo <= W360/2. NaN: "hi > y ? hi : y" is y when either is NaN,
 * dropping what came before, so taken from the last stage back to the yaw coming in, hi and lo span
 * the stages before the first NaN one and the yaw coming in (NaN when that is: 0); from a NaN stage
 * on, d and p are NaN, which the tests let through as well. */
static inline int yaw_in_reach(double *g, double yaw, double w, double half) {
    double hi = stage_at(g, STAGES - 1)[GDF_YAW], lo = hi;
#pragma GCC unroll 16
    for (int k = STAGES - 2; k >= 0; k--) {
        double y = stage_at(g, k)[GDF_YAW];
        hi = hi > y ? hi : y;
        lo = lo < y ? lo : y;
    }
    hi = hi > yaw ? hi : yaw;
    lo = lo < yaw ? lo : yaw;
    double reach = hero_py_max(hero_py_max(hi, -lo), hi - lo);  /* NaN when hi and lo are */
    return (reach <= half) & (fabs(w - 0.5) < 0.5 - 0x1p-53);  /* 0 <= w <= 1 - 2^-52 (NaN: 0) */
}

static void smooth(double *g, const double *gs, const double *in) {
    double w = gs[GS_SMOOTH_WEIGHT], w360 = gs[GS_W360], half = w360 / 2;
    hero_vd v[8 / HERO_VN];
    for (int q = 0; q < 8 / HERO_VN; q++) v[q] = hero_vd_load(in + GDF_X + HERO_VN * q);
    hero_v2d yaw = hero_v2d_load(in + GDF_YAW);  /* the yaw and its rate */
    if (yaw_in_reach(g, in[GDF_YAW], w, half)) {
#pragma GCC unroll 16
        for (int k = 0; k < STAGES; k++) {
            double *f = stage_at(g, k);
            hero_v2d fy = hero_v2d_load(f + GDF_YAW);
            yaw = fy + w * (yaw - fy);
            hero_v2d_store(f + GDF_YAW, yaw);
            smooth_path(f, v, w);
        }
        return;
    }
    int k = 0;
#pragma GCC unroll 16
    for (; k < STAGES; k++) {
        double *f = stage_at(g, k);
        hero_v2d fy = hero_v2d_load(f + GDF_YAW);
        hero_v2d d = yaw - fy;
        hero_v2d p = fy + w * d;
        if ((fabs(d[0]) > half) | (fabs(p[0]) > half)) break;  /* both tested: one branch */
        yaw = p;
        hero_v2d_store(f + GDF_YAW, p);
        smooth_path(f, v, w);
    }
    double yaw_p = yaw[0], yaw_v = yaw[1];
    for (; k < STAGES; k++) {
        double *f = stage_at(g, k);
        double d = yaw_p - f[GDF_YAW];
        if (fabs(d) > half) d = remainder(d, w360);
        yaw_p = f[GDF_YAW] + w * d;
        if (fabs(yaw_p) > half) yaw_p = remainder(yaw_p, w360);
        f[GDF_YAW] = yaw_p;
        yaw_v = f[GDF_YAW_V] + w * (yaw_v - f[GDF_YAW_V]);
        f[GDF_YAW_V] = yaw_v;
        smooth_path(f, v, w);
    }
}

/* reference(state) with the cosine c and the sine s of the state's yaw given (hero_sincos_steps of
 * state[8]): the LQR needs the same two, so a step that runs both computes them once. */
void hero_guidance_reference_cs(double *g, const double *gs, const double *state, double c, double s) {
    double T = gs[GS_PERIOD];
    double x = state[0], y = state[1], z = state[2], yaw = state[8];
    double mode = g[GD_MODE];
    double ax, ay, cx, cy, qx, qy;
    if (piece_len(g) > 0) {
        advance_path(g, gs, x, y, T);
        double *piece = piece_at(g, 0);
        if (mode == GDM_GOTO && g[GD_WAITING] == 0) {
            g[GD_Z_GOAL] = piece[GDP_Z_GOAL];
            if (!isnan(piece[GDP_HEADING])) g[GD_YAW_GOAL] = piece[GDP_HEADING];
        }
        double px, py, tx, ty;
        piece_point(piece, g[GD_S], &px, &py, &tx, &ty);
        double v = g[GD_V], a = g[GD_A];
        g[GD_RX] = px;
        g[GD_RY] = py;
        g[GD_RVX] = tx * v;
        g[GD_RVY] = ty * v;
        ax = tx * a;  /* along the path: jerk-limited, so continuous */
        ay = ty * a;
        cx = gs[GS_DRAG_PER_S] * g[GD_RVX];  /* against the drag */
        cy = gs[GS_DRAG_PER_S] * g[GD_RVY];
        qx = qy = 0.0;
        if (piece[GDP_TURN] != 0) {
            double cen = piece[GDP_TURN] * v * v / piece[GDP_RADIUS];  /* centripetal, towards the inside */
            qx = -ty * cen;
            qy = tx * cen;
            cx += qx;
            cy += qy;
        }
        if (piece_len(g) == 1 && g[GD_S] >= piece[GDP_LENGTH] && v == 0.0 && g[GD_WAITING] == 0)
            pieces_clear(g);  /* at rest at the end of the path */
    } else {
        g[GD_RVX] = g[GD_RVY] = 0.0;
        ax = ay = cx = cy = qx = qy = 0.0;
    }
    /* altitude and yaw references */
    double *zx = g + GD_Z_P;
    if (zx[GDA_GOAL] != zx[GDA_P] || zx[GDA_V] != 0 || zx[GDA_A] != 0) {
        double z_err = zx[GDA_GOAL] - zx[GDA_P];
        int hold = fabs(zx[GDA_P] - z) > gs[GS_Z_LEAD] && (zx[GDA_P] - z) * z_err > 0;
        axis_step(zx, z_err, gs[GS_CLIMB_RATE], gs[GS_DESCENT_RATE], gs[GS_VERTICAL_ACCEL], gs[GS_JERK], T,
                  hold, gs);
    }
    double *yx = g + GD_YAW_P;
    if (yx[GDA_GOAL] != yx[GDA_P] || yx[GDA_V] != 0 || yx[GDA_A] != 0) {
        double w360 = gs[GS_W360];
        double y_err = remainder(yx[GDA_GOAL] - yx[GDA_P], w360);
        double lead = remainder(stage_at(g, STAGES - 1)[GDF_YAW] - yaw, w360);  /* of the yaw flown */
        int hold = fabs(lead) > gs[GS_YAW_LEAD] && lead * y_err > 0;
        axis_step(yx, y_err, gs[GS_YAW_RATE], gs[GS_YAW_RATE], gs[GS_YAW_ACCEL],
                  gs[GS_YAW_JERK], T, hold, gs);
        if (yx[GDA_P] > w360 / 2 || yx[GDA_P] <= -w360 / 2) {
            yx[GDA_P] = remainder(yx[GDA_P], w360);
            yx[GDA_GOAL] = yx[GDA_P] + remainder(yx[GDA_GOAL] - yx[GDA_P], w360);
        }
    }
    /* the reference flown (smooth), then lifted out of the turns, and the attitude and the cyclic it needs */
    double q0x = stage_at(g, STAGES - 1)[GDF_QX], q0y = stage_at(g, STAGES - 1)[GDF_QY];
    double in[GDF_COUNT];
    in[GDF_X] = g[GD_RX];
    in[GDF_Y] = g[GD_RY];
    in[GDF_VX] = g[GD_RVX];
    in[GDF_VY] = g[GD_RVY];
    in[GDF_AX] = cx + ax;
    in[GDF_AY] = cy + ay;
    in[GDF_QX] = qx;
    in[GDF_QY] = qy;
    in[GDF_YAW] = yx[GDA_P];
    in[GDF_YAW_V] = yx[GDA_V];
    smooth(g, gs, in);
    if (g[GD_V] == 0.0 && g[GD_A] == 0.0) settle(g, gs, yx);
    const double *flown = stage_at(g, STAGES - 1);
    /* out of the turns: the smoothed centripetal acceleration times CORNER_LIFT, and its first and
     * second differences for the velocity and the acceleration (one trajectory) */
    double m = gs[GS_CORNER_LIFT];
    qx = flown[GDF_QX];
    qy = flown[GDF_QY];
    double dqx = qx - q0x, dqy = qy - q0y;
    double fx = flown[GDF_X] - m * qx, fy = flown[GDF_Y] - m * qy;
    double fvx = flown[GDF_VX] - m * dqx / T, fvy = flown[GDF_VY] - m * dqy / T;
    ax = flown[GDF_AX] - m * (dqx - g[GD_DQX]) / (T * T);
    ay = flown[GDF_AY] - m * (dqy - g[GD_DQY]) / (T * T);
    g[GD_DQX] = dqx;
    g[GD_DQY] = dqy;
    double k = gs[GS_ATT_PER_ACCEL];
    double bx_ff = -k * (c * ay - s * ax);
    double by_ff = k * (c * ax + s * ay);
    g[GD_FF1] = (bx_ff - g[GD_BX]) / T * gs[GS_CYCLIC_PER_RATE_X];
    g[GD_FF2] = (by_ff - g[GD_BY]) / T * gs[GS_CYCLIC_PER_RATE_Y];
    g[GD_BX] = bx_ff;
    g[GD_BY] = by_ff;
    /* arrival */
    double tx_ = g[GD_TARGET_X], ty_ = g[GD_TARGET_Y], tz_ = g[GD_TARGET_Z];
    if (mode == GDM_VERTICAL) {
        g[GD_ARRIVED] = fabs(z - tz_) <= gs[GS_TOLERANCE_Z] ? 1.0 : 0.0;
    } else if (mode == GDM_GOTO) {
        if (g[GD_WAITING] != 0) {
            const double *piece = piece_at(g, 0);  /* waiting holds its leg in place */
            if (fabs(z - piece[GDP_Z_GOAL]) <= gs[GS_TOLERANCE_Z] &&
                (isnan(piece[GDP_HEADING]) ||
                 fabs(remainder(piece[GDP_HEADING] - yaw, gs[GS_W360])) <= gs[GS_HEADING_TOLERANCE])) {
                g[GD_WAITING] = 0.0;
                g[GD_PHASE] = 2.0;
            }
        } else if (g[GD_LEG_VID] >= g[GD_TARGET_VID]) {
            int inside;
            if (!isnan(g[GD_ACCEPTANCE]))
                inside = hero_py_hypot(x - tx_, y - ty_) <= g[GD_ACCEPTANCE];
            else
                inside = fabs(x - tx_) <= gs[GS_TOLERANCE_XY] && fabs(y - ty_) <= gs[GS_TOLERANCE_XY];
            g[GD_ARRIVED] = inside && fabs(z - tz_) <= gs[GS_TOLERANCE_Z] ? 1.0 : 0.0;
        }
    }
    double *ref = g + GD_REF0;
    ref[0] = fx;
    ref[1] = fy;
    ref[2] = zx[GDA_P];
    ref[3] = fvx;
    ref[4] = fvy;
    ref[5] = zx[GDA_V];
    ref[6] = bx_ff;
    ref[7] = by_ff;
    ref[8] = flown[GDF_YAW];
    ref[9] = flown[GDF_YAW_V];
    ref[10] = gs[GS_HOVER_RPM];
}

/* reference(state): advance one period; writes x^h to GD_REF0..10 and the feedforward inputs
 * to GD_FF0..4 (only FF1 and FF2, the cyclic, change). state: the 11-value x (reads x, y, z, Bz). */
void hero_guidance_reference(double *g, const double *gs, const double *state) {
    double s, c;
    hero_sincos_steps(state[8], &s, &c);
    hero_guidance_reference_cs(g, gs, state, c, s);
}

/* -- four guidances side by side (pack.h) ----------------------------------------------------------
 * The step of hero_guidance_reference_cs a cruising guidance takes, lane by lane the same operations:
 * in GOTO mode, not waiting, moving, its altitude and heading axes at rest on its first piece's, its
 * plan's vertices all kept; a step that would end the piece, stop the motion (settle) or wrap a
 * stage's yaw is left to the lanes alone (the pack writes nothing before it knows). */

/* Whether a guidance may cruise: all a cruising step asks but its motion (GD_V > 0). GOTO, not waiting,
 * its altitude and heading axes at rest on the goals the step sets from its first piece (so they stay
 * at rest), no plan vertex to drop; a cruising step keeps all of it. */
static int may_cruise(double *g) {
    if (piece_len(g) == 0 || g[GD_MODE] != GDM_GOTO || g[GD_WAITING] != 0) return 0;
    const double *first = piece_at(g, 0);
    double heading = first[GDP_HEADING], yaw_goal = isnan(heading) ? g[GD_YAW_GOAL] : heading;
    if (!(first[GDP_Z_GOAL] == g[GD_Z_P] && g[GD_Z_V] == 0.0 && g[GD_Z_A] == 0.0 &&
          yaw_goal == g[GD_YAW_P] && g[GD_YAW_V] == 0.0 && g[GD_YAW_A] == 0.0))
        return 0;
    double keep = hero_py_min(first[GDP_VID], g[GD_TARGET_VID]);  /* advance_path's while drops none */
    return !(plan_len(g) > 0 && plan_at(g, 0)[GDV_VID] < keep);
}

int hero_guidance_cruises(double *g) { return may_cruise(g) && g[GD_V] > 0.0; }

void hero_guidance_pack_load(hero_pack *p, int j, double *g, const double *gs) {
    for (int k = 0; k < GD_COUNT; k++) p->guid[k][j] = g[k];
    int pieces = piece_len(g);
    const double *first = pieces > 0 ? piece_at(g, 0) : 0;
    for (int k = 0; k < GDP_COUNT; k++) p->piece[k][j] = first ? first[k] : 0.0;
    int stop_here = pieces == 1 || (pieces > 1 && piece_at(g, 1)[GDP_STOP_BEFORE] != 0);
    p->stop_here[j] = stop_here;
    /* advance_path's distance ahead past the first piece: the next piece's stopping distance */
    p->ahead_stop[j] = pieces > 1 && !stop_here ?
        stopping_distance(piece_at(g, 1)[GDP_VE], gs[GS_BRAKE_FRACTION] * gs[GS_ACCEL], gs) : 0.0;
    p->cruise[j] = may_cruise(g);
}

void hero_guidance_pack_store(const hero_pack *p, int j, double *g) {
    for (int k = 0; k < GD_COUNT; k++) g[k] = p->guid[k][j];
}

static inline hero_v4d py_min4(hero_v4d a, hero_v4d b) { return sel(b < a, b, a); }
static inline hero_v4d py_max4(hero_v4d a, hero_v4d b) { return sel(b > a, b, a); }

static inline hero_v4d speed_command4(hero_v4d error, hero_v4d v_max, double brake, const double *gs) {
    hero_v4d d = vabs(error);
    hero_v4d v = d / gs[GS_STOP_TAU];
    hero_v4d b = vsqrt(2.0 * brake * d);
    v = sel(b < v, b, v);
    v = sel(v > v_max, v_max, v);
    return sel(error > 0.0, v, -v);
}

static inline hero_v4d stopping_distance4(hero_v4d v, double brake, const double *gs) {
    v = vabs(v);
    return py_max4(v * v / (2.0 * brake), v * gs[GS_STOP_TAU]);
}

static inline hero_v4d ramp_lead4(hero_v4d v, hero_v4d a, double brake, double jerk) {
    hero_v4d forward = sel(v >= 0.0, a, -a);
    return vabs(v) * (sel(forward > 0.0, forward, bc(0.0)) + brake) / jerk;
}

static inline void track4(hero_v4d v, hero_v4d a, hero_v4d v_cmd, double accel, double jerk, double T,
                          hero_v4d *v_out, hero_v4d *a_out) {
    hero_v4d ev = v_cmd - v;
    hero_v4d d = vabs(ev);
    double half = 0.5 * T, da = jerk * T;
    hero_v4d a_des = jerk * (vsqrt(half * half + 2.0 * d / jerk) - half);
    a_des = sel(a_des > d / T, d / T, a_des);
    a_des = sel(a_des > accel, bc(accel), a_des);
    a_des = sel(ev < 0.0, -a_des, a_des);
    hero_v4d next = sel(a_des > a + da, a + da, sel(a_des < a - da, a - da, a_des));
    hero_v4m still = (d == 0.0) & (a == 0.0);
    *v_out = sel(still, v, v + next * T);
    *a_out = sel(still, bc(0.0), next);
}

#define G(K) P(guid, GD_##K)
#define GF(k, ch) P(guid, GD_SMOOTH0 + (k) * GDF_COUNT + GDF_##ch)
#define PC(K) P(piece, GDP_##K)
#define SET(K, v) st(p->guid[GD_##K], v)

int hero_guidance_pack_reference(hero_pack *p, const double *gs) {
    const hero_v4d zero = bc(0.0);
    double T = gs[GS_PERIOD], w = gs[GS_SMOOTH_WEIGHT], half = gs[GS_W360] / 2;
    hero_v4d x = P(plant, PLANT_X), y = P(plant, PLANT_Y), z = P(plant, PLANT_Z);
    hero_v4d V = G(V), A = G(A), S = G(S), heading = PC(HEADING), yaw_p = G(YAW_P);
    if (lanes((ld(p->cruise) != 0.0) & (V > 0.0)) != ALL_LANES) return 0;  /* each may cruise (may_cruise), moving */
    /* the goals this step sets from the piece (the heading's unless it is None): its axes rest on them */
    hero_v4d z_goal = PC(Z_GOAL), yaw_goal = sel(heading != heading, G(YAW_GOAL), heading);
    /* the smoothing's yaws within reach (yaw_in_reach's test, lane by lane; NaN: alone) */
    hero_v4d hi = yaw_p, lo = yaw_p;
    hero_v4m nan = yaw_p != yaw_p;
    for (int k = 0; k < STAGES; k++) {
        hero_v4d f = GF(k, YAW);
        hi = sel(f > hi, f, hi);
        lo = sel(f < lo, f, lo);
        nan |= f != f;
    }
    hero_v4m reach = (hi <= half) & (lo >= -half) & (hi - lo <= half) & ~nan;
    if (lanes(reach) != ALL_LANES || !(fabs(w - 0.5) < 0.5 - 0x1p-53)) return 0;
    /* advance_path */
    hero_v4d length = PC(LENGTH);
    hero_v4d rem = length - S;
    double brake = gs[GS_BRAKE_FRACTION] * gs[GS_ACCEL], jerk = gs[GS_JERK];
    hero_v4d v_cmd = py_min4(py_min4(G(SPEED), bc(gs[GS_CRUISE_SPEED])), PC(VLIM));
    hero_v4m stop_here = ld(p->stop_here) != 0.0;
    hero_v4d ahead = sel(stop_here, rem, ld(p->ahead_stop) + rem);
    hero_v4d lead = ramp_lead4(V, A, brake, jerk);
    hero_v4m braking = ahead - lead < stopping_distance4(v_cmd, brake, gs);
    if (lanes(braking)) {
        hero_v4d v_end = speed_command4(sel(ahead > lead, ahead - lead, zero), v_cmd, brake, gs);
        hero_v4m crawl = (v_end == 0.0) & (ahead > 0.0);
        v_end = sel(crawl, speed_command4(ahead, v_cmd, brake, gs) * 0.5, v_end);
        v_cmd = sel(braking & (v_end < v_cmd), v_end, v_cmd);
    }
    {  /* beyond */
        hero_v4d dx = GF(STAGES - 1, X) - x, dy = GF(STAGES - 1, Y) - y;
        double r = gs[GS_MAX_LEAD], l = r * r;
        hero_v4d d = dx * dx + dy * dy;
        hero_v4m far = d > l * (1.0 + 1e-12), near = d < l * (1.0 - 1e-12);
        int tie = ~lanes(far | near) & ALL_LANES;
        for (int j = 0; j < HERO_PACK; j++)
            if (tie >> j & 1) far[j] = beyond(dx[j], dy[j], r) ? -1 : 0;
        v_cmd = sel(far, zero, v_cmd);
    }
    hero_v4d v, a;
    track4(V, A, v_cmd, gs[GS_ACCEL], jerk, T, &v, &a);
    hero_v4m stopped = v <= 0.0;
    a = sel(stopped & (a < 0.0), zero, a);
    v = sel(stopped, zero, v);
    hero_v4d s = S + v * T;
    double snap = gs[GS_SNAP];
    s = sel(stop_here & (length - s < snap) & (v * T < 2 * snap + rem), length, s);
    if (lanes((s >= length) | ((v == 0.0) & (a == 0.0)))) return 0;  /* the piece ends, or it settles */
    /* from here on it is written */
    SET(S, s);
    SET(V, v);
    SET(A, a);
    SET(SETTLED, sel(v > 0.0, zero, G(SETTLED)));
    hero_v4d vid = PC(VID);
    SET(LEG_VID, vid);
    SET(Z_GOAL, z_goal);
    SET(YAW_GOAL, yaw_goal);
    /* piece_point at s: a line, or an arc (its cosine and sine libm's, lane by lane) */
    hero_v4d turn = PC(TURN), tx = PC(UX), ty = PC(UY);
    hero_v4d px = PC(X0) + tx * s, py = PC(Y0) + ty * s;
    hero_v4m arc = turn != 0.0;
    int arcs = lanes(arc);
    if (arcs) {
        hero_v4d radius = PC(RADIUS), ang = PC(ANG0) + turn * s / radius, cx = PC(CX), cy = PC(CY);
        for (int j = 0; j < HERO_PACK; j++)
            if (arcs >> j & 1) {
                double c = cos(ang[j]), sn = sin(ang[j]);
                px[j] = cx[j] + radius[j] * c;
                py[j] = cy[j] + radius[j] * sn;
                tx[j] = -turn[j] * sn;
                ty[j] = turn[j] * c;
            }
    }
    SET(RX, px);
    SET(RY, py);
    hero_v4d rvx = tx * v, rvy = ty * v;
    SET(RVX, rvx);
    SET(RVY, rvy);
    hero_v4d ax = tx * a, ay = ty * a;
    hero_v4d cx = gs[GS_DRAG_PER_S] * rvx, cy = gs[GS_DRAG_PER_S] * rvy, qx = zero, qy = zero;
    if (arcs) {
        hero_v4d cen = turn * v * v / PC(RADIUS);
        qx = sel(arc, -ty * cen, zero);
        qy = sel(arc, tx * cen, zero);
        cx = sel(arc, cx + qx, cx);
        cy = sel(arc, cy + qy, cy);
    }
    /* the smoothing: no stage's yaw wraps (above) */
    hero_v4d q0x = GF(STAGES - 1, QX), q0y = GF(STAGES - 1, QY);
    hero_v4d in[GDF_COUNT];
    in[GDF_X] = px; in[GDF_Y] = py; in[GDF_VX] = rvx; in[GDF_VY] = rvy;
    in[GDF_AX] = cx + ax; in[GDF_AY] = cy + ay; in[GDF_QX] = qx; in[GDF_QY] = qy;
    in[GDF_YAW] = yaw_p; in[GDF_YAW_V] = G(YAW_V);
    for (int k = 0; k < STAGES; k++)
#pragma GCC unroll 10
        for (int ch = 0; ch < GDF_COUNT; ch++) {
            double *slot = p->guid[GD_SMOOTH0 + k * GDF_COUNT + ch];
            hero_v4d f = ld(slot);
            in[ch] = f + w * (in[ch] - f);
            st(slot, in[ch]);
        }
    /* out of the turns, the attitude and the cyclic it needs */
    double m = gs[GS_CORNER_LIFT], ka = gs[GS_ATT_PER_ACCEL];
    hero_v4d c = P(cs, 0), sn = P(cs, 1);
    qx = in[GDF_QX];
    qy = in[GDF_QY];
    hero_v4d dqx = qx - q0x, dqy = qy - q0y;
    hero_v4d fx = in[GDF_X] - m * qx, fy = in[GDF_Y] - m * qy;
    hero_v4d fvx = in[GDF_VX] - m * dqx / T, fvy = in[GDF_VY] - m * dqy / T;
    ax = in[GDF_AX] - m * (dqx - G(DQX)) / (T * T);
    ay = in[GDF_AY] - m * (dqy - G(DQY)) / (T * T);
    SET(DQX, dqx);
    SET(DQY, dqy);
    hero_v4d bx_ff = -ka * (c * ay - sn * ax);
    hero_v4d by_ff = ka * (c * ax + sn * ay);
    SET(FF1, (bx_ff - G(BX)) / T * gs[GS_CYCLIC_PER_RATE_X]);
    SET(FF2, (by_ff - G(BY)) / T * gs[GS_CYCLIC_PER_RATE_Y]);
    SET(BX, bx_ff);
    SET(BY, by_ff);
    /* arrival on the target's leg */
    hero_v4m leg = vid >= G(TARGET_VID);
    if (lanes(leg)) {
        hero_v4d tx_ = G(TARGET_X), ty_ = G(TARGET_Y), acceptance = G(ACCEPTANCE);
        hero_v4m inside = (vabs(x - tx_) <= gs[GS_TOLERANCE_XY]) & (vabs(y - ty_) <= gs[GS_TOLERANCE_XY]);
        int radius = lanes(leg & (acceptance == acceptance));
        for (int j = 0; j < HERO_PACK; j++)
            if (radius >> j & 1) inside[j] = hero_py_hypot(x[j] - tx_[j], y[j] - ty_[j]) <= acceptance[j] ? -1 : 0;
        hero_v4m arrived = inside & (vabs(z - G(TARGET_Z)) <= gs[GS_TOLERANCE_Z]);
        SET(ARRIVED, sel(leg, sel(arrived, bc(1.0), zero), G(ARRIVED)));
    }
    hero_v4d ref[11] = {fx, fy, G(Z_P), fvx, fvy, G(Z_V), bx_ff, by_ff, in[GDF_YAW], in[GDF_YAW_V],
                        bc(gs[GS_HOVER_RPM])};
    for (int k = 0; k < 11; k++) st(p->guid[GD_REF0 + k], ref[k]);
    return 1;
}
#undef G
#undef GF
#undef PC
#undef SET
