/* The MARVIN airframe's step (model/marvin.py MarvinAirframe.step with its _blow), composed
 * from the compiled parts in the same order, and a group of them stepped together.
 *
 *   air at the true position (wind.c) -> guidance on the estimate (guidance.c)
 *   -> control law (law.c) or, idle, the idle inputs -> plant (plant.c)
 *   -> sensors and Kalman filter (sensors.c, estimator.c; none for the truth)
 *
 * struct hero_airframe holds the addresses of one airframe's arrays (state and
 * constants of each part, see the *_layout.py modules); the Python side
 * (model/kernel/airframe.py) fills it. No globals, no allocation.
 *
 *   int  hero_airframe_step(const hero_airframe *a);
 *       one step; returns the refills the next step needs (HERO_REFILL_* bits: the
 *       owner refills those noise blocks from their generators before stepping again).
 *       With a recorder's buffer attached (rec, rec_rows rows of REC_COUNT) the step
 *       writes its row (record_layout.py ROW) at row rec_state[RS_ROWS] and counts it, while
 *       there is room (the recorder hands over a full buffer before the next step).
 *   void hero_group_fly(long n, const long *lanes, const hero_airframe *const *afs,
 *                       const double *watch, double *logs, long log_steps,
 *                       long *flagged, long *n_flagged, long *refill, long *n_refill);
 *       steps lanes[0..n) (indices into afs and into the AW_COUNT-wide rows of watch) lane
 *       after lane, each until after a step it needs its logic (its watch, sitl/core/vehicle.py
 *       Watch; it is flagged) or a refill before its next step (the watch's AW_AT_STEP bounds
 *       it: BatchRun's is at most its max_steps, CompiledGroup.fly_steps' the steps asked); each
 *       step appends a row of sitl/runtime/batch.py LOG_COLUMNS to the lane's log
 *       (log_steps rows each, kept while there is room). The lanes are independent, so
 *       each flies as it would alone (and as round after round would fly it), and one
 *       vehicle's row stays in the cache for all its steps instead of N rows streaming
 *       through it every round. Four packable lanes of one design (packable(), pack.h) fly
 *       side by side instead, each as it would alone; a lane leaves its pack when it is
 *       flagged, and flagged lists the lanes in the order they were flagged.
 */
#include "physics.h"
#include "pack.h"

int hero_sensors_measure(double *ss, const double *sc, const double *plant);
int hero_estimator_update(double *es, const double *ec, const double *mc, double *ss,
                          const double *sc, const double *plant, const double *command);
int hero_wind_sample(double *ws, const double *wc, double time_s, double z_mm,
                     double vx_mm_s, double vy_mm_s, double *air);
void hero_plant_step(double *s, const double *c, const double *u);
int hero_law_actuation_cs(double *ls, const double *lc, const double *x, const double *ref,
                          const double *ff, int integrate, double c, double s);
void hero_law_reset_on_ground(double *ls, const double *lc, const double *command);
void hero_guidance_reference_cs(double *g, const double *gs, const double *state, double c, double s);

#define HERO_REFILL_SENSORS 1
#define HERO_REFILL_WIND 2

typedef struct {
    double *af;
    double *plant; const double *plant_c;
    double *law; const double *law_c;
    double *guid; const double *guid_s;
    double *est; const double *est_c; const double *model_c; /* est NULL: the truth estimator */
    double *sens; const double *sens_c;
    double *wind; const double *wind_c;                      /* wind NULL: still air */
    long sens_rows, wind_rows;                               /* the noise blocks' sizes in rows */
    double *rec; long rec_rows;                              /* a recorder's buffer (NULL: none) */
    double *rec_state;                                       /* its RS_* state (with rec) */
} hero_airframe;

static int wind_quiet(const double *w) {
    /* WindField.quiet: no mean wind (a mean is 0 only for speed 0), no turbulence, no gust -- the four
     * slots == 0.0 at once: a double is +0.0 or -0.0 when its bits but the sign are all zero */
    unsigned long long b[4];
    __builtin_memcpy(b + 0, w + WIND_MEAN_X, 8);
    __builtin_memcpy(b + 1, w + WIND_MEAN_Y, 8);
    __builtin_memcpy(b + 2, w + WIND_KIND, 8);
    __builtin_memcpy(b + 3, w + WIND_N_GUSTS, 8);
    return ((b[0] | b[1] | b[2] | b[3]) << 1) == 0;
}

static void outputs(double *out, const double *p) {
    /* CompiledHelicopterModel.outputs: x..Bz, then Wx, Wy, Wz, Wr */
    for (int i = 0; i < 9; i++) out[i] = p[PLANT_X + i];
    out[9] = p[PLANT_WX]; out[10] = p[PLANT_WY]; out[11] = p[PLANT_WZ]; out[12] = p[PLANT_WR];
}

static void record_row(const hero_airframe *a) {
    /* the recorder's row after the step (record_layout.py ROW), while its buffer has room */
    double *af = a->af, *rs = a->rec_state;
    long k = (long)rs[RS_ROWS];
    if (k >= a->rec_rows) return;
    double *row = a->rec + k * REC_COUNT;
    outputs(row + REC_OUT_X, a->plant);
    outputs(row + REC_EST_X, a->est ? a->est + EST_MODEL0 : a->plant);
    for (int i = 0; i < 5; i++) row[REC_SPC + i] = a->law[LAW_CMD0 + i];
    for (int i = 0; i < 11; i++) row[REC_REF0 + i] = a->guid[GD_REF0 + i];
    row[REC_WIND_X] = af[AF_AIR_X]; row[REC_WIND_Y] = af[AF_AIR_Y]; row[REC_WIND_Z] = af[AF_AIR_Z];
    double drag = a->est ? a->model_c[PLANTC_DRAG] : 0.0;  /* the on-board model's (1/s) */
    for (int i = 0; i < 3; i++)  /* OnBoardModelEstimator.wind_estimate_mm_s: the disturbance / drag */
        row[REC_WIND_EST_X + i] = drag > 0.0 ? a->est[EST_D0 + i] / drag : NAN;
    row[REC_STEP] = af[AF_STEPS];
    row[REC_IDLE] = a->guid[GD_MODE] == GDM_IDLE ? 1.0 : 0.0;
    row[REC_SATURATED] = af[AF_SATURATED];
    row[REC_QUEUED] = rs[RS_VEH0]; row[REC_CAPACITY] = rs[RS_VEH1]; row[REC_MAY_SEND] = rs[RS_VEH2];
    row[REC_HOVER] = rs[RS_VEH3]; row[REC_FLYING] = rs[RS_VEH4]; row[REC_ARMED] = rs[RS_VEH5];
    row[REC_HEALTH] = rs[RS_VEH6]; row[REC_FAILSAFE] = rs[RS_VEH7];
    rs[RS_ROWS] = (double)(k + 1);
}

/* hero_airframe_step, inlined into hero_group_fly's loop too (no call, no saving and restoring of
 * registers around each step) */
static inline __attribute__((always_inline)) int airframe_step(const hero_airframe *a) {
    double *af = a->af, *plant = a->plant;
    int refill = 0;
    /* _blow */
    if (a->wind == 0 || wind_quiet(a->wind)) {
        if (af[AF_AIR_MOVING] != 0.0) {
            plant[PLANT_WIND_X] = plant[PLANT_WIND_Y] = plant[PLANT_WIND_Z] = 0.0;
            af[AF_AIR_X] = af[AF_AIR_Y] = af[AF_AIR_Z] = 0.0;
            af[AF_AIR_MOVING] = 0.0;
        }
    } else {
        long long period_ms = llround(a->plant_c[PLANTC_T] * 1000.0);  /* MarvinAirframe._period_ms */
        double time_s = (double)((long long)af[AF_STEPS] * period_ms) / 1000.0;
        hero_wind_sample(a->wind, a->wind_c, time_s, plant[PLANT_Z], plant[PLANT_VX], plant[PLANT_VY],
                         af + AF_AIR_X);
        plant[PLANT_WIND_X] = af[AF_AIR_X];
        plant[PLANT_WIND_Y] = af[AF_AIR_Y];
        plant[PLANT_WIND_Z] = af[AF_AIR_Z];
        af[AF_AIR_MOVING] = 1.0;
    }
    const double *state = a->est ? a->est + EST_MODEL0 : plant + PLANT_X;
    const double *cmd = a->law + LAW_CMD0;  /* the command sent: the law's last (MarvinAirframe.step) */
    if (a->guid[GD_MODE] == GDM_IDLE) {
        hero_law_reset_on_ground(a->law, a->law_c, a->guid_s + GS_U_IDLE0);
        af[AF_SATURATED] = 0.0;
    } else {
        /* the guidance's and the law's yaw: one cos and one sin, those of the plant step that left this
         * yaw when it did (state is a plant-shaped state: the plant's or the on-board model's) */
        double c, s;
        if (state[PLANT_TRIG_BZ - PLANT_X] == state[8]) {
            c = state[PLANT_COS_YAW - PLANT_X];
            s = state[PLANT_SIN_YAW - PLANT_X];
        } else {
            hero_sincos_steps(state[8], &s, &c);
        }
        hero_guidance_reference_cs(a->guid, a->guid_s, state, c, s);
        int clamped = hero_law_actuation_cs(a->law, a->law_c, state, a->guid + GD_REF0, a->guid + GD_FF0,
                                            plant[PLANT_ON_GROUND] == 0.0, c, s);
        af[AF_SATURATED] = clamped ? 1.0 : 0.0;
    }
    hero_plant_step(plant, a->plant_c, cmd);
    if (a->est) {
        hero_estimator_update(a->est, a->est_c, a->model_c, a->sens, a->sens_c, plant, cmd);
        if (a->sens_rows - (long)a->sens[SENS_ROW] < SENSOR_ROWS_PER_STEP) refill |= HERO_REFILL_SENSORS;
    }
    if (a->wind && a->wind_rows - (long)a->wind[WIND_ROW] < WIND_ROWS_PER_STEP) refill |= HERO_REFILL_WIND;
    af[AF_STEPS] += 1.0;
    if (a->rec) record_row(a);
    return refill;
}

int hero_airframe_step(const hero_airframe *a) { return airframe_step(a); }

static int watching(const double *w) {
    /* whether the watch waits for more than its step (AW_AT_STEP): the flags that gate needs_logic's
     * events, each of them (an event added there is added here) */
    return w[AW_ARRIVED] != 0.0 || w[AW_GROUND] != 0.0 || w[AW_SETTLE] > 0.0 || w[AW_CRASH] != 0.0;
}

/* where a lane's plant, law and guidance states are while it flies: its rows (stride 1), or its
 * lane of a pack (pack.h: stride HERO_PACK), the guidance's there only while its pack cruises */
typedef struct { const double *plant, *law; long stride; const double *guid; long guid_stride; } lane_view;

static int needs_logic(lane_view v, const hero_airframe *a, const double *w) {
    /* an event of the watch after the step, but its step bound (hero_group_fly tests that); each
     * gated by its flag, the flags watching() lists */
#define PL(K) v.plant[(K) * v.stride]
#define GU(K) v.guid[(K) * v.guid_stride]
    if (w[AW_ARRIVED] != 0.0 && GU(GD_ARRIVED) != 0.0) return 1;
    if (w[AW_GROUND] != 0.0 && PL(PLANT_ON_GROUND) != 0.0) return 1;
    if (w[AW_SETTLE] > 0.0 && GU(GD_REF0 + 5) == 0.0 && fabs(PL(PLANT_Z) - GU(GD_REF0 + 2)) <= w[AW_SETTLE]
        && fabs(PL(PLANT_VZ)) <= w[AW_SETTLE]) return 1;
    if (w[AW_CRASH] != 0.0) {
        if (PL(PLANT_TOUCHDOWN) < -w[AW_CRASH_SPEED]) return 1;
        double bx = fabs(PL(PLANT_BX)), by = fabs(PL(PLANT_BY));
        if ((bx > by ? bx : by) > w[AW_CRASH_TILT]) return 1;
    }
    return 0;
}

static void log_row(lane_view v, const hero_airframe *a, double *log, long log_steps) {
    long k = (long)a->af[AF_STEPS] - 1;
    if (k < 0 || k >= log_steps) return;
    double *row = log + k * LOG_COUNT;
    row[LOG_X] = PL(PLANT_X); row[LOG_Y] = PL(PLANT_Y); row[LOG_Z] = PL(PLANT_Z);
    row[LOG_VX] = PL(PLANT_VX); row[LOG_VY] = PL(PLANT_VY);
    for (int i = 0; i < 5; i++) row[LOG_SPC + i] = v.law[(LAW_CMD0 + i) * v.stride];
    row[LOG_REF_VX] = GU(GD_REF0 + 3); row[LOG_REF_VY] = GU(GD_REF0 + 4);
    row[LOG_SATURATED] = a->af[AF_SATURATED];
#undef PL
#undef GU
}

/* a lane flown alone, from its rows: step after step until it is flagged or needs a refill */
static void fly_alone(const hero_airframe *a, long i, const double *w, double *log, long log_steps,
                      long *flagged, long *nf, long *refill, long *nr) {
    /* the watch stays as it is while the group flies: what it waits for is read once a lane */
    double at_step = w[AW_AT_STEP];
    int events = watching(w);
    lane_view v = {a->plant, a->law, 1, a->guid, 1};
    for (;;) {
        int need = airframe_step(a);
        if (log_steps > 0) log_row(v, a, log, log_steps);
        int flag = a->af[AF_STEPS] >= at_step || (events && needs_logic(v, a, w));
        if (flag) flagged[(*nf)++] = i;
        if (need) refill[(*nr)++] = i;
        if (flag || need) break;
    }
}

/* Whether the pack steps a lane as airframe_step would: the truth estimate, air that stays still (no
 * wind to sample, none moving to stop, no noise block to refill), no recorder, a guidance that is not
 * idle and no actuator faults -- none of which a step changes. */
static int packable(const hero_airframe *a) {
    return a->est == 0 && a->rec == 0 && a->guid[GD_MODE] != GDM_IDLE && a->plant[PLANT_FAULTED] == 0.0 &&
           (a->wind == 0 || (wind_quiet(a->wind) && a->af[AF_AIR_MOVING] == 0.0 &&
                             a->wind_rows - (long)a->wind[WIND_ROW] >= WIND_ROWS_PER_STEP));
}

/* The lanes in a pack: which airframe each slot holds, with its watch and log, and one design's law. */
typedef struct {
    hero_pack p;
    const double *law_c;  /* the design of the lanes in the pack (all share it), its gains spread in p */
    const double *guid_s; /* and their guidance's settings */
    int used;             /* slots 0 .. used - 1 hold lanes */
    int cruising;         /* their guidances are in the pack, cruising side by side (else in their rows) */
    long lane[HERO_PACK];
    const hero_airframe *a[HERO_PACK];
    const double *w[HERO_PACK];
    double *log[HERO_PACK];
    double at_step[HERO_PACK];
    int events[HERO_PACK];
} pack_lanes;

static inline lane_view pack_view(const pack_lanes *k, int j) {
    if (k->cruising) return (lane_view){&k->p.plant[0][j], &k->p.law[0][j], HERO_PACK, &k->p.guid[0][j], HERO_PACK};
    return (lane_view){&k->p.plant[0][j], &k->p.law[0][j], HERO_PACK, k->a[j]->guid, 1};
}

/* the pack's guidances back to their rows, where they step alone */
static void pack_stop_cruising(pack_lanes *k) {
    if (!k->cruising) return;
    for (int j = 0; j < k->used; j++) hero_guidance_pack_store(&k->p, j, k->a[j]->guid);
    k->cruising = 0;
}

/* a lane into the pack's next slot, lane j: its plant and law states and its plant constants (the pack
 * stops cruising: its guidances step from their rows until the four cruise) */
static void pack_enter(pack_lanes *k, long i, const hero_airframe *a, const double *w, double *log) {
    pack_stop_cruising(k);
    int j = k->used++;
    if (j == 0) {  /* the pack's design: its lanes share it */
        if (a->law_c != k->law_c) hero_pack_spread_gains(&k->p, a->law_c);
        k->law_c = a->law_c;
        k->guid_s = a->guid_s;
    }
    for (int f = 0; f < PLANT_COUNT; f++) k->p.plant[f][j] = a->plant[f];
    for (int f = 0; f < PLANTC_COUNT; f++) k->p.plant_c[f][j] = a->plant_c[f];
    for (int f = 0; f < LAW_COUNT; f++) k->p.law[f][j] = a->law[f];
    k->lane[j] = i; k->a[j] = a; k->w[j] = w; k->log[j] = log;
    k->at_step[j] = w[AW_AT_STEP];
    k->events[j] = watching(w);
}

/* slot j's lane out of the pack: its states back to its rows; the last slot's lane takes slot j (its
 * column of every array of the pack) */
static void pack_leave(pack_lanes *k, int j) {
    const hero_airframe *a = k->a[j];
    for (int f = 0; f < PLANT_COUNT; f++) a->plant[f] = k->p.plant[f][j];
    for (int f = 0; f < LAW_COUNT; f++) a->law[f] = k->p.law[f][j];
    if (k->cruising) hero_guidance_pack_store(&k->p, j, a->guid);
    int last = --k->used;
    if (j == last) return;
    double (*column)[HERO_PACK] = (double (*)[HERO_PACK])&k->p;  /* every [slot][lane] array of the pack */
    for (size_t f = 0; f < sizeof k->p / sizeof column[0]; f++) column[f][j] = column[f][last];
    k->lane[j] = k->lane[last]; k->a[j] = k->a[last]; k->w[j] = k->w[last]; k->log[j] = k->log[last];
    k->at_step[j] = k->at_step[last]; k->events[j] = k->events[last];
}

/* airframe_step of the four lanes of a full pack: their guidances side by side while the four cruise
 * (moved into the pack when they all would, back to their rows when a step is not each one's cruise),
 * else each alone on its rows (reading the pack's plant: x, y, z and Bz, all
 * hero_guidance_reference_cs reads of the state), its reference and feedforward copied for the law;
 * then the law and the plant of the four side by side */
static void pack_step(pack_lanes *k) {
    hero_pack *p = &k->p;
    for (int j = 0; j < HERO_PACK; j++) {  /* the yaw's cosine and sine: the plant step's, or taken */
        if (p->plant[PLANT_TRIG_BZ][j] == p->plant[PLANT_BZ][j]) {
            p->cs[0][j] = p->plant[PLANT_COS_YAW][j];
            p->cs[1][j] = p->plant[PLANT_SIN_YAW][j];
        } else {
            hero_sincos_steps(p->plant[PLANT_BZ][j], &p->cs[1][j], &p->cs[0][j]);
        }
    }
    if (!k->cruising) {
        int all = 1;
        for (int j = 0; j < HERO_PACK && all; j++) all = hero_guidance_cruises(k->a[j]->guid);
        if (all) {
            for (int j = 0; j < HERO_PACK; j++) hero_guidance_pack_load(p, j, k->a[j]->guid, k->guid_s);
            k->cruising = 1;
        }
    }
    if (!(k->cruising && hero_guidance_pack_reference(p, k->guid_s))) {
        pack_stop_cruising(k);
        for (int j = 0; j < HERO_PACK; j++) {
            const hero_airframe *a = k->a[j];
            double state[9];
            state[0] = p->plant[PLANT_X][j];
            state[1] = p->plant[PLANT_Y][j];
            state[2] = p->plant[PLANT_Z][j];
            state[8] = p->plant[PLANT_BZ][j];
            hero_guidance_reference_cs(a->guid, a->guid_s, state, p->cs[0][j], p->cs[1][j]);
            for (int f = 0; f < 11; f++) p->guid[GD_REF0 + f][j] = a->guid[GD_REF0 + f];
            for (int f = 0; f < 5; f++) p->guid[GD_FF0 + f][j] = a->guid[GD_FF0 + f];
        }
    }
    int clamped = hero_pack_law(p, k->law_c);
    for (int j = 0; j < HERO_PACK; j++) k->a[j]->af[AF_SATURATED] = clamped >> j & 1 ? 1.0 : 0.0;
    hero_pack_plant(p);
}

/* a full pack flown until at least one of its lanes is flagged (packed lanes need no refills): those
 * leave it */
static void fly_pack(pack_lanes *k, long log_steps, long *flagged, long *nf) {
    for (;;) {
        pack_step(k);
        int leaving = 0;
        for (int j = 0; j < HERO_PACK; j++) {
            const hero_airframe *a = k->a[j];
            a->af[AF_STEPS] += 1.0;
            lane_view v = pack_view(k, j);
            if (log_steps > 0) log_row(v, a, k->log[j], log_steps);
            if (a->af[AF_STEPS] >= k->at_step[j] || (k->events[j] && needs_logic(v, a, k->w[j])))
                leaving |= 1 << j;
        }
        if (leaving) {
            for (int j = 0; j < HERO_PACK; j++)
                if (leaving >> j & 1) flagged[(*nf)++] = k->lane[j];
            for (int j = HERO_PACK - 1; j >= 0; j--)  /* from the last slot: a slot moved in has left already */
                if (leaving >> j & 1) pack_leave(k, j);
            return;
        }
    }
}

void hero_group_fly(long n, const long *lanes, const hero_airframe *const *afs, const double *watch,
                    double *logs, long log_steps, long *flagged, long *n_flagged, long *refill, long *n_refill) {
    long nf = 0, nr = 0;
    pack_lanes k;
    k.used = 0;
    k.cruising = 0;
    k.law_c = 0;  /* no design's gains spread yet */
    long j = 0;
    for (;;) {  /* lane after lane, four packable ones of one design side by side */
        while (k.used < HERO_PACK && j < n) {
            long i = lanes[j++];
            const hero_airframe *a = afs[i];
            double *log = logs + i * log_steps * LOG_COUNT;
            const double *w = watch + i * AW_COUNT;
            if (packable(a) && (k.used == 0 || (a->law_c == k.law_c && a->guid_s == k.guid_s)))
                pack_enter(&k, i, a, w, log);
            else fly_alone(a, i, w, log, log_steps, flagged, &nf, refill, &nr);
        }
        if (k.used < HERO_PACK) break;
        fly_pack(&k, log_steps, flagged, &nf);
    }
    while (k.used > 0) {  /* the last lanes, fewer than a pack: alone */
        int last = k.used - 1;
        const hero_airframe *a = k.a[last];
        long i = k.lane[last];
        const double *w = k.w[last];
        double *log = k.log[last];
        pack_leave(&k, last);
        fly_alone(a, i, w, log, log_steps, flagged, &nf, refill, &nr);
    }
    *n_flagged = nf;
    *n_refill = nr;
}
