/* The model runtime (see model_runtime.h). Hand-written, shared by every model. */
#include <math.h>

#include "model_runtime.h"

void model_set_start_values(MODEL_DATA *m) {
    int i;
    for (i = 0; i < MODEL_NX; i++) m->x[i] = 0.0;
    for (i = 0; i < MODEL_N_VARS; i++) {
        if (VAR_KIND[i] == MODEL_KIND_PARAMETER) m->p[VAR_INDEX[i]] = VAR_START[i];
        if (VAR_KIND[i] == MODEL_KIND_INPUT) m->u[VAR_INDEX[i]] = VAR_START[i];
    }
    m->solved = 0;
}

void model_changed(MODEL_DATA *m) { m->solved = 0; }

/* Before every call: a generated function may use arg beyond its own arguments as scratch. */
static void point_arguments(MODEL_DATA *m) {
    m->arg[0] = m->x;
    m->arg[1] = m->u;
    m->arg[2] = m->p;
    m->arg[3] = m->solution;
}

static void solve(MODEL_DATA *m) {
    int i, k;
    if (m->solved) return;
    for (k = 0; k < MODEL_N_SOLVES; k++) {
        for (i = 0; i < MODEL_SOLVE_SIZE[k]; i++) m->solution[MODEL_SOLVE_OFFSET[k] + i] = NAN;
        point_arguments(m);
        m->res[0] = m->solution + MODEL_SOLVE_OFFSET[k];
        (void)MODEL_SOLVES[k](m->arg, m->res, m->iw, m->w, 0); /* a failure leaves NaN: the model checks s */
    }
    m->solved = 1;
}

ModelStatus model_check_parameters(MODEL_DATA *m, int *which) {
    int i;
    for (i = 0; i < MODEL_N_VARS; i++) {
        double value;
        if (VAR_KIND[i] != MODEL_KIND_PARAMETER) continue;
        value = m->p[VAR_INDEX[i]];
        *which = i;
        if (!isfinite(value)) return MODEL_PARAMETER_NOT_FINITE;
        if (value < VAR_MIN[i] || value > VAR_MAX[i]) return MODEL_PARAMETER_OUT_OF_RANGE;
    }
    m->arg[0] = m->p;
    m->res[0] = m->violated;
    if (MODEL_CHECK(m->arg, m->res, m->iw, m->w, 0) != 0) return MODEL_CHECK_FAILED;
    for (i = 0; i < MODEL_N_CHECKS; i++) {
        *which = i;
        if (m->violated[i] != 0.0) return MODEL_CHECK_VIOLATED;
    }
    return MODEL_OK;
}

ModelStatus model_initial_state(MODEL_DATA *m, int *which) {
    int i;
    m->arg[0] = m->p;
    m->res[0] = m->x;
    m->solved = 0;
    if (MODEL_INITIAL(m->arg, m->res, m->iw, m->w, 0) != 0) return MODEL_INITIAL_FAILED;
    for (i = 0; i < MODEL_NX; i++) {
        *which = i;
        if (!isfinite(m->x[i])) return MODEL_INITIAL_NOT_FINITE;
    }
    return MODEL_OK;
}

/* The signature CasADi gives every generated function. */
typedef int (*ModelFunction)(const double **arg, double **res, long long int *iw, double *w, int mem);

/* result = function(x, u, p, s), through the solve stages if x, u or p changed since they ran. */
static int evaluate(MODEL_DATA *m, ModelFunction function, double *result) {
    solve(m);
    point_arguments(m);
    m->res[0] = result;
    return function(m->arg, m->res, m->iw, m->w, 0);
}

ModelStatus model_outputs(MODEL_DATA *m) {
    int i;
    if (evaluate(m, MODEL_OUTPUT, m->y) == 0) return MODEL_OK;
    for (i = 0; i < MODEL_NY; i++) m->y[i] = NAN;
    return MODEL_OUTPUT_FAILED;
}

ModelStatus model_update(MODEL_DATA *m) {
    int i;
    if (evaluate(m, MODEL_UPDATE, m->x_next) != 0) return MODEL_UPDATE_FAILED;
    for (i = 0; i < MODEL_NX; i++) m->x[i] = m->x_next[i]; /* a loop, not memcpy: libm only */
    m->solved = 0;
    return MODEL_OK;
}

double model_step_size(const MODEL_DATA *m) {
#if MODEL_STEP_PARAMETER >= 0
    return m->p[MODEL_STEP_PARAMETER];
#else
    (void)m;
    return MODEL_STEP_SIZE;
#endif
}

long long model_internal_steps(double h, double dt, int exact) {
    double steps, n;
    if (!(dt > 0.0 && isfinite(dt))) return 0;
    steps = h / dt;
    if (!(steps >= 0.5 && steps < MODEL_MAX_STEPS)) return 0; /* written so that NaN fails */
    n = floor(steps + 0.5);
    if (fabs(steps - n) > MODEL_STEP_TOLERANCE * n || (exact && n != 1.0)) return 0;
    return (long long)n;
}
