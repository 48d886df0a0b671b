/* A pack: four vehicles' guidances, plants and control laws stepped side by side, one vehicle to a
 * lane of a four-double vector (an AVX register; two SSE2 ones without AVX), by hero_group_fly
 * (airframe.c).
 *
 * The pack holds its lanes' guidance state (not its rings), plant state, plant constants and law
 * state [slot][lane] (slot K of lane j at field[K][j]), loaded from their rows when a vehicle enters
 * the pack and stored back when it leaves (or when its guidance steps alone: a step that is not
 * every lane's cruise, guidance.c). Each lane does its scalar twin's operations
 * (hero_guidance_reference_cs, hero_law_actuation_cs, hero_plant_step) in the same order,
 * element-wise IEEE: the same bits. Branches become masks and blends; the rare ones (a yaw to
 * wrap, a command beyond 2^30, an arc's cosine, an acceptance radius's hypot) run lane by lane as
 * the scalar code does. */
#pragma once
#include "physics.h"
#ifdef __AVX__
#include <immintrin.h>
#endif

#define HERO_PACK 4
typedef double hero_v4d __attribute__((vector_size(8 * HERO_PACK)));
typedef long long hero_v4m __attribute__((vector_size(8 * HERO_PACK)));

/* every member a [slot][lane] array of doubles (or one [lane] row): airframe.c moves a lane by its
 * column of all of them */
typedef struct {
    double guid[GD_COUNT][HERO_PACK];        /* the lanes' guidance states but their rings (guidance_layout.py) */
    double piece[GDP_COUNT][HERO_PACK];      /* their paths' first pieces, as loaded */
    double cruise[HERO_PACK];                /* 1: the lane may cruise (but for its motion; as loaded) */
    double stop_here[HERO_PACK];             /* 1: its path stops at the end of its first piece */
    double ahead_stop[HERO_PACK];            /* else the stopping distance from the next piece's entry speed */
    double plant[PLANT_COUNT][HERO_PACK];    /* the lanes' plant states (plant_layout.py) */
    double plant_c[PLANTC_COUNT][HERO_PACK]; /* their plant constants */
    double law[LAW_COUNT][HERO_PACK];        /* their law states (law_layout.py) */
    double cs[2][HERO_PACK];                 /* cos and sin of each lane's yaw (the plant's Bz) */
    /* the design's grouped gains and their masks (LAWC_GK0.., LAWC_GM0..) each spread over the four
     * lanes, as hero_pack_spread_gains leaves them for hero_pack_law */
    double gk[4 * HERO_LAW_MAX_STATES][HERO_PACK], gm[4 * HERO_LAW_MAX_STATES][HERO_PACK];
} hero_pack;
_Static_assert(sizeof(hero_pack) % sizeof(double[HERO_PACK]) == 0, "a pack is rows of HERO_PACK doubles");

/* the design lc's grouped gains and masks into p->gk and p->gm (once per design a pack flies) */
void hero_pack_spread_gains(hero_pack *p, const double *lc);

/* hero_law_actuation_cs for the four lanes, one design (lc, its gains spread) for all: x is each
 * lane's plant state, the reference and the feedforward its guidance's (guid[GD_REF0..], guid[GD_FF0..]),
 * the integrals may grow where the plant is off the ground; the command is left in law[LAW_CMD0..4].
 * Returns the lanes that clamped an input, bit j for lane j. */
int hero_pack_law(hero_pack *p, const double *lc);

/* whether the guidance g would cruise this step (hero_guidance_pack_reference's test of a lane, on its rows) */
int hero_guidance_cruises(double *g);

/* lane j's guidance g (its rows) into the pack, with what its cruise needs of its path, and back */
void hero_guidance_pack_load(hero_pack *p, int j, double *g, const double *gs);
void hero_guidance_pack_store(const hero_pack *p, int j, double *g);

/* hero_guidance_reference_cs of the four lanes (one design's settings gs; the state each lane's plant,
 * the yaw's cosine and sine cs) when each lane cruises: goes to its target along its first piece,
 * moving, its altitude and heading held, this step ending neither the piece nor the motion, and no
 * smoothing stage's yaw to wrap. Returns 1 when it stepped them, 0 (nothing changed) when a lane does
 * not cruise: then each guidance is stepped alone, from its rows. */
int hero_guidance_pack_reference(hero_pack *p, const double *gs);

/* hero_plant_step for the four lanes, each with its own constants, flying law[LAW_CMD0..4]; the plants
 * must be free of actuator faults (PLANT_FAULTED 0). */
void hero_pack_plant(hero_pack *p);

/* -- vector helpers of the pack's code (pack.c, guidance.c) -- */
static inline hero_v4d ld(const double *p) { hero_v4d v; __builtin_memcpy(&v, p, sizeof v); return v; }
static inline void st(double *p, hero_v4d v) { __builtin_memcpy(p, &v, sizeof v); }
static inline hero_v4d bc(double x) { return (hero_v4d){x, x, x, x}; }
_Static_assert(HERO_PACK == 4, "bc() and the lane lists are four wide");
/* lane by lane: a where the mask is set, else b */
static inline hero_v4d sel(hero_v4m m, hero_v4d a, hero_v4d b) {
#ifdef __AVX__
    return (hero_v4d)_mm256_blendv_pd((__m256d)b, (__m256d)a, (__m256d)m);
#else
    return (hero_v4d)((m & (hero_v4m)a) | (~m & (hero_v4m)b));
#endif
}
/* the lanes of a mask that are set, bit j for lane j */
static inline int lanes(hero_v4m m) {
#ifdef __AVX__
    return _mm256_movemask_pd((__m256d)m);
#else
    return (int)((m[0] & 1) | (m[1] & 2) | (m[2] & 4) | (m[3] & 8));
#endif
}
#define ALL_LANES ((1 << HERO_PACK) - 1)
static inline hero_v4d vabs(hero_v4d v) { return (hero_v4d)((hero_v4m)v & ~(hero_v4m)bc(-0.0)); }
static inline hero_v4d vsqrt(hero_v4d v) {
#ifdef __AVX__
    return (hero_v4d)_mm256_sqrt_pd((__m256d)v);
#else
    for (int j = 0; j < HERO_PACK; j++) v[j] = __builtin_sqrt(v[j]);
    return v;
#endif
}
/* a lane's slot K of a pack field as a vector */
#define P(field, K) ld(p->field[K])
