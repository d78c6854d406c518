/* The master's inner loop in C: the prepared calls of orchestration/master.py, run step after step
 * without returning to Python. Python prepares every operation (which FMU function, which instance,
 * which value references, which buffers), this loop only calls them in order; what a step does is
 * decided in master.py alone.
 *
 * Built by orchestration/native_loop.py with the platform's C compiler (-ffp-contract=off, so that
 * t_k = t_0 + k h is rounded as Python rounds it). */
#include <stddef.h>
#include <string.h>

typedef int (*set_real_fn)(void *component, const unsigned int *refs, size_t n, const double *values);
typedef int (*get_real_fn)(void *component, const unsigned int *refs, size_t n, double *values);
typedef int (*do_step_fn)(void *component, double t, double h, int no_set_fmu_state_prior);

enum { OP_COPY = 0, OP_SET_REAL = 1, OP_GET_REAL = 2, OP_DO_STEP = 3 };

/* One call. COPY: memmove(values, source, count bytes). SET_REAL / GET_REAL: count values of refs from
 * or into values. DO_STEP: from the loop's current t over h. */
typedef struct {
    int kind;
    void *function;
    void *component;
    const unsigned int *refs;
    size_t count;
    double *values;
    const double *source;
} step_op;

typedef struct {
    const step_op *before;   /* at each t_k, before its row is recorded */
    size_t n_before;
    const step_op *after;    /* after recording: the steps to t_k+1 */
    size_t n_after;
    double t0, h;
    const double *schedule;  /* inputs from arrays, one row of schedule_width per t_k (may be NULL) */
    size_t schedule_width;
    double *step_inputs;     /* where the row of t_k is copied */
    const double *outputs;   /* the shared output buffer, recorded whole */
    size_t row_length;
    double *table;           /* (steps + 1) rows of row_length */
    double *times;
} step_loop;

/* Runs a list of calls; returns the index of the first whose status is above fmi2Warning (its status in
 * *status), or -1. */
static long run_ops(const step_op *ops, size_t n, double t, double h, int *status)
{
    for (size_t i = 0; i < n; ++i) {
        const step_op *op = &ops[i];
        int s = 0;
        switch (op->kind) {
        case OP_COPY:
            memmove(op->values, op->source, op->count);
            continue;
        case OP_SET_REAL:
            s = ((set_real_fn)op->function)(op->component, op->refs, op->count, op->values);
            break;
        case OP_GET_REAL:
            s = ((get_real_fn)op->function)(op->component, op->refs, op->count, op->values);
            break;
        case OP_DO_STEP:
            s = ((do_step_fn)op->function)(op->component, t, h, 1);
            break;
        default:
            s = 4;
        }
        if (s > 1) { /* fmi2Discard, fmi2Error, fmi2Fatal */
            *status = s;
            return (long)i;
        }
    }
    return -1;
}

/* The calls of ops once, at t (prologue). Returns -1, or the failed call's index (status in *status). */
long ppc_run_ops(const step_op *ops, size_t n, double t, double h, int *status)
{
    return run_ops(ops, n, t, h, status);
}

/* Steps k = first, first + 1, ...: at each, the inputs of t_k, the before calls and the row of t_k; then, unless k
 * is `last`, the after calls (the steps to t_k+1). Returns after the row of `last` (last + 1), or once the after
 * calls of end - 1 have run (end): the next k to run. On a failed call it returns the k it failed at, with
 * *failed the call's index in before (>= 0) or n_before + its index in after, and *status its status. */
long ppc_run_steps(const step_loop *loop, long first, long end, long last, long *failed, int *status)
{
    *failed = -1;
    for (long k = first;;) {
        const double t = loop->t0 + (double)k * loop->h;
        if (loop->schedule_width)
            memcpy(loop->step_inputs, loop->schedule + (size_t)k * loop->schedule_width,
                   loop->schedule_width * sizeof(double));
        long i = run_ops(loop->before, loop->n_before, t, loop->h, status);
        if (i >= 0) {
            *failed = i;
            return k;
        }
        loop->times[k] = t;
        memcpy(loop->table + (size_t)k * loop->row_length, loop->outputs, loop->row_length * sizeof(double));
        if (k == last)
            return k + 1;
        i = run_ops(loop->after, loop->n_after, t, loop->h, status);
        if (i >= 0) {
            *failed = (long)loop->n_before + i;
            return k;
        }
        if (++k == end)
            return k;
    }
}
