@{header}
#ifndef DOFC_REFERENCE_H
#define DOFC_REFERENCE_H

#include <stdint.h>

#define REF_STEPS @{steps}u
#define REF_EVERY @{every}u /* ref_u holds every REF_EVERY-th step */
#define REF_SAFE_ON @{safe_on}u /* dofc_enter_safe before this step */
#define REF_SAFE_OFF @{safe_off}u /* dofc_exit_safe before this step */
#define REF_MISSING_HISTORY @{missing_history}u /* counter at the end */
#define REF_TOL_N @{tol_n} /* N: tolerance(real) * max|u|, rounded down */

typedef struct {
    uint32_t step;
    uint32_t seq;
    float y0; /* m/s^2 */
    float y1; /* m */
} ref_event_t;

static const ref_event_t ref_events[] = {
@{events}
};

/* measured rho per sample (held over DOFC_STEPS_PER_SAMPLE steps) */
static const float ref_rho[@{n_rho}] = {
@{rho_rows}
};

/* u (N) of the float64 Python model at steps 0, REF_EVERY, 2 REF_EVERY, ... */
static const float ref_u[@{n_u}] = {
@{u_rows}
};

#endif /* DOFC_REFERENCE_H */
