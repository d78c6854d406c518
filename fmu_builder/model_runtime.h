/*
 * The model runtime: the one evaluation protocol of a model built from CasADi functions, shared
 * by the FMU (fmi2_wrapper.c), the exported real-time library (<prefix>.c) and the timing
 * harness of the benchmark (orchestration/paper/step_bench.c). Hand-written; the model comes from
 * the generated "model_config.h":
 *
 *   MODEL_NX, MODEL_NU, MODEL_NP, MODEL_NY                 sizes
 *   MODEL_NS                                               length of the solve stages' results (0: none)
 *   MODEL_N_SOLVES, MODEL_SOLVES[], MODEL_SOLVE_OFFSET[], MODEL_SOLVE_SIZE[]  the solve stages, where
 *                                                          each writes its part of the solution
 *   MODEL_SZ_ARG, MODEL_SZ_RES, MODEL_SZ_IW, MODEL_SZ_W    CasADi work sizes (max over the functions)
 *   MODEL_STEP_SIZE                                        internal step dt (s)
 *   MODEL_STEP_PARAMETER                                   slot of p holding dt at run time, or -1
 *   MODEL_EXACT_STEP                                       1: h must equal dt; 0: h a whole multiple of dt
 *   MODEL_N_CHECKS, CHECK_MESSAGE[]                        parameter conditions and their messages
 *   MODEL_N_WARNINGS, WARNING_SLOT[], WARNING_MESSAGE[]    outputs whose nonzero value is a warning
 *   MODEL_N_VARS, VAR_KIND[], VAR_INDEX[], VAR_IS_INTEGER[], VAR_NAME[], VAR_START[],
 *   VAR_MIN[], VAR_MAX[]                                   the variables by value reference
 *   MODEL_SOLVES[k](arg, res, iw, w, mem)  s_k = solve_k(x, u, p), the parts output and update share
 *   MODEL_UPDATE(arg, res, iw, w, mem)     x_next = update(x, u, p, s), one internal step
 *   MODEL_OUTPUT(arg, res, iw, w, mem)     y = output(x, u, p, s)
 *   MODEL_INITIAL(arg, res, iw, w, mem)    x0 = initial(p)
 *   MODEL_CHECK(arg, res, iw, w, mem)      violated = check(p), nonzero entries refuse the parameters
 *   MODEL_RUNTIME(name)                    the model-unique name of a runtime function
 *   MODEL_DATA                             optional: the struct the runtime works on (else ModelData)
 *
 * The generated functions return 0 on success (CasADi's convention). The protocol: each solve
 * stage's part of s is prefilled with NaN and the stage's return code ignored, so that a solver
 * that gives up leaves NaN in its own part for the model to detect; the stages run once per x, u
 * and p, then output and update take their result.
 *
 * Failure policy, for every caller: each function returns a ModelStatus, and the caller must
 * handle anything but MODEL_OK. A failed output evaluation leaves every output NaN (a failure must
 * not look like a value); a failed update leaves the state as it was.
 *
 * The runtime's external names are model-unique (MODEL_RUNTIME), so that two models link into one
 * binary. No heap, no globals, nothing of libc but libm.
 */
#ifndef MODEL_RUNTIME_H
#define MODEL_RUNTIME_H

#include "model_config.h"
#include "model_data.h"

#ifndef MODEL_DATA
typedef struct {
    MODEL_DATA_FIELDS(MODEL_NX, MODEL_NU, MODEL_NP, MODEL_NY, MODEL_NS, MODEL_N_CHECKS, MODEL_SZ_ARG,
                      MODEL_SZ_RES, MODEL_SZ_IW, MODEL_SZ_W)
} ModelData;
#define MODEL_DATA ModelData
#endif

/* Kinds of variable in VAR_KIND. */
enum { MODEL_KIND_PARAMETER = 0, MODEL_KIND_INPUT = 1, MODEL_KIND_OUTPUT = 2 };

/* What a runtime function found; `which` (where given) names the item at fault. */
typedef enum {
    MODEL_OK = 0,
    MODEL_PARAMETER_NOT_FINITE,   /* which: the parameter's value reference */
    MODEL_PARAMETER_OUT_OF_RANGE, /* which: the parameter's value reference; [VAR_MIN, VAR_MAX] expected */
    MODEL_CHECK_FAILED,           /* the check function returned an error */
    MODEL_CHECK_VIOLATED,         /* which: the condition, CHECK_MESSAGE[which] */
    MODEL_INITIAL_FAILED,         /* the initial function returned an error */
    MODEL_INITIAL_NOT_FINITE,     /* which: the state entry */
    MODEL_OUTPUT_FAILED,          /* the output function returned an error: y is all NaN */
    MODEL_UPDATE_FAILED           /* the update function returned an error: x is unchanged */
} ModelStatus;

#define model_set_start_values MODEL_RUNTIME(set_start_values)
#define model_changed MODEL_RUNTIME(changed)
#define model_check_parameters MODEL_RUNTIME(check_parameters)
#define model_initial_state MODEL_RUNTIME(initial_state)
#define model_outputs MODEL_RUNTIME(outputs)
#define model_update MODEL_RUNTIME(update)
#define model_step_size MODEL_RUNTIME(step_size)
#define model_internal_steps MODEL_RUNTIME(internal_steps)

/* p and u to their start values, x to zero. */
void model_set_start_values(MODEL_DATA *m);

/* To call after writing x, u or p directly: the solve stages must run again. */
void model_changed(MODEL_DATA *m);

/* Each parameter finite and in its range (in value-reference order), then the check function. */
ModelStatus model_check_parameters(MODEL_DATA *m, int *which);

/* x = initial(p), every entry finite. */
ModelStatus model_initial_state(MODEL_DATA *m, int *which);

/* y = output(x, u, p, s), through the solve stages if x, u or p changed since they last ran. */
ModelStatus model_outputs(MODEL_DATA *m);

/* One internal step: x = update(x, u, p, s), through the solve stages if needed. */
ModelStatus model_update(MODEL_DATA *m);

/* The internal step dt (s): MODEL_STEP_SIZE, or the parameter MODEL_STEP_PARAMETER. */
double model_step_size(const MODEL_DATA *m);

/*
 * The step-size rule: the number n >= 1 of internal steps dt (s) in a communication step h (s), or
 * 0 if h is not a whole number of them (exactly one if `exact`), or h or dt is not a positive
 * finite number. h/dt may differ from n by MODEL_STEP_TOLERANCE * n: room for h and dt rounded
 * as decimals and for h summed from many steps, far below any real mismatch. Fewer than
 * MODEL_MAX_STEPS: one doStep runs its internal steps synchronously (it cannot be cancelled), so
 * it must return in bounded time. step_rule.py is the same rule in Python.
 */
#define MODEL_STEP_TOLERANCE 1e-9
#define MODEL_MAX_STEPS 1e6
long long model_internal_steps(double h, double dt, int exact);

#endif
