/*
 * Timing harness for the generated C of one model: runs the runtime's outputs and then its
 * update (the solve stages, output and update: one internal step, what a sample costs) N times
 * from the initial state, timing each, and prints the median, the maximum and the 99.9th percentile in
 * nanoseconds (and, for a model with the QP solver, -DPPC_HAS_DAQP, the most iterations of one of its solves).
 * Arguments: N; an input file ("-" for the start values), whose
 * rows of MODEL_NU numbers are used in turn, sample by sample, cyclically (each pass over them from the
 * initial state again, so that every pass repeats the same steps); then
 * pairs "slot value" that override parameters (slot in p). Exits nonzero, with a message, if
 * the initial state or an evaluation fails. Hand-written; compiled against the FMU's sources.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "model_runtime.h"
#ifdef PPC_HAS_DAQP
#include "daqp_support.h"
#endif

static int compare(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* Exits with `code` and says why on stderr. */
static int fail(int code, const char *why) {
    fprintf(stderr, "step_bench: %s\n", why);
    return code;
}

static double now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec * 1e9 + (double)t.tv_nsec;
}

int main(int argc, char **argv) {
    long n = argc > 1 ? atol(argv[1]) : 10000, k;
    int i, which;
    static ModelData m;
    double *times = malloc((size_t)n * sizeof(double)), checksum = 0.0;
    /* PPC_STEP_LOG names a file for one line per step: its time (ns) and, with the QP solver, the most
     * iterations of one of its solves. */
    FILE *step_log = getenv("PPC_STEP_LOG") ? fopen(getenv("PPC_STEP_LOG"), "w") : NULL;
    double *rows = NULL;
    long n_rows = 0;
    if (times == NULL || n < 1) return fail(1, "N must be a positive number of steps");
    model_set_start_values(&m);
    if (argc > 2 && strcmp(argv[2], "-") != 0) {
        FILE *file = fopen(argv[2], "r");
        double value;
        long count = 0, capacity = 1024;
        if (file == NULL) return fail(3, "the input file cannot be opened");
        rows = malloc((size_t)capacity * sizeof(double));
        while (rows != NULL && fscanf(file, "%lf", &value) == 1) {
            if (count == capacity) {
                double *grown = realloc(rows, 2 * (size_t)capacity * sizeof(double));
                if (grown == NULL) {
                    free(rows);
                    rows = NULL;
                    break;
                }
                rows = grown;
                capacity *= 2;
            }
            rows[count++] = value;
        }
        fclose(file);
        n_rows = MODEL_NU > 0 ? count / MODEL_NU : 0;
        if (rows == NULL || n_rows < 1) return fail(4, "the input file holds no row of MODEL_NU numbers");
    }
    for (i = 3; i + 1 < argc; i += 2) {
        long slot = atol(argv[i]);
        if (slot < 0 || slot >= MODEL_NP) return fail(2, "a parameter slot is outside 0..MODEL_NP-1");
        m.p[slot] = atof(argv[i + 1]);
    }
    if (model_check_parameters(&m, &which) != MODEL_OK) return fail(7, "the parameters are refused by the model's check");
    if (model_initial_state(&m, &which) != MODEL_OK) {
        fprintf(stderr, "the initial state failed or is not finite for these parameters\n");
        return 5;
    }
    for (k = 0; k < n; k++) {
        double start;
        ModelStatus status;
        if (n_rows > 0) {
            if (k > 0 && k % n_rows == 0 && model_initial_state(&m, &which) != MODEL_OK)
                return fail(5, "the initial state failed at the start of a pass");
            memcpy(m.u, rows + (k % n_rows) * MODEL_NU, sizeof m.u);
            model_changed(&m);
        }
        start = now_ns();
        status = model_outputs(&m);
        if (status == MODEL_OK) status = model_update(&m);
        times[k] = now_ns() - start;
        if (step_log != NULL) {
#ifdef PPC_HAS_DAQP
            fprintf(step_log, "%.1f %d\n", times[k], ppc_daqp_take_iterations());
#else
            fprintf(step_log, "%.1f\n", times[k]);
#endif
        }
        if (status != MODEL_OK) {
            fprintf(stderr, "internal step %ld: the %s function failed\n", k,
                    status == MODEL_OUTPUT_FAILED ? "output" : "update");
            return 6;
        }
    }
    for (i = 0; i < MODEL_NX; i++) checksum += m.x[i]; /* keeps the work observable */
    for (i = 0; i < MODEL_NY; i++) checksum += m.y[i];
    if (step_log != NULL) fclose(step_log);
    qsort(times, (size_t)n, sizeof(double), compare);
    printf("%.1f %.1f %.1f %.17g", times[n / 2], times[n - 1], times[(long)(0.999 * (double)(n - 1))], checksum);
#ifdef PPC_HAS_DAQP
    printf(" %d", ppc_daqp_max_iterations()); /* the most iterations of one QP solve over the run */
#endif
    printf("\n");
    free(times);
    free(rows);
    return 0;
}
