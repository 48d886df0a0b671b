/* A pack: four vehicles' plants and control laws stepped side by side, one vehicle to a lane of a
 * four-double vector (an AVX register; two SSE2 ones without AVX), by hero_group_fly (airframe.c).
 *
 * The pack holds its lanes' plant state, plant constants and law state [slot][lane] (slot K of lane j
 * at field[K][j]), loaded from their rows when a vehicle enters the pack and stored back when it
 * leaves; the guidance stays in its rows and runs lane by lane (guidance.c). Each lane does its
 * scalar twin's operations (plant.c's hero_plant_step, law.c's hero_law_actuation_cs) in the same
 * order, element-wise IEEE: the same bits. Branches become masks and blends; the rare ones (a yaw
 * to wrap, a command beyond 2^30) run per lane as the scalar code does. */
#pragma once
#include "physics.h"

#define HERO_PACK 4
typedef double hero_v4d __attribute__((vector_size(8 * HERO_PACK)));
typedef long long hero_v4m __attribute__((vector_size(8 * HERO_PACK)));

typedef struct {
    double plant[PLANT_COUNT][HERO_PACK];    /* the lanes' plant states (plant_layout.py) */
    double plant_c[PLANTC_COUNT][HERO_PACK]; /* their plant constants */
    double law[LAW_COUNT][HERO_PACK];        /* their law states (law_layout.py) */
    double cs[2][HERO_PACK];                 /* cos and sin of each lane's yaw (the plant's Bz) */
    /* the design's grouped gains and their masks (LAWC_GK0.., LAWC_GM0..) each spread over the four
     * lanes, as hero_pack_spread_gains leaves them for hero_pack_law */
    double gk[4 * HERO_LAW_MAX_STATES][HERO_PACK], gm[4 * HERO_LAW_MAX_STATES][HERO_PACK];
} hero_pack;

/* the design lc's grouped gains and masks into p->gk and p->gm (once per design a pack flies) */
void hero_pack_spread_gains(hero_pack *p, const double *lc);

/* hero_law_actuation_cs for the four lanes, one design (lc, its gains spread) for all: x is each lane's plant state,
 * ref and ff point at each lane's 11 reference values and 5 feedforward inputs, the integrals may
 * grow where the plant is off the ground; the command is left in law[LAW_CMD0..4]. Returns the lanes
 * that clamped an input, bit j for lane j. */
int hero_pack_law(hero_pack *p, const double *lc, const double *const ref[HERO_PACK],
                  const double *const ff[HERO_PACK]);

/* hero_plant_step for the four lanes, each with its own constants, flying law[LAW_CMD0..4]; the plants
 * must be free of actuator faults (PLANT_FAULTED 0). */
void hero_pack_plant(hero_pack *p);
