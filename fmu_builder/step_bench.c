/*
 * Timing harness for the generated C of one model: evaluates the solve stage,
 * the outputs and then the update (one internal step, what a sample costs) N times from the
 * initial state, timing each, and prints the median, the maximum and the 99.9th percentile in
 * nanoseconds. Arguments: N; an input file ("-" for the start values), whose
 * rows of MODEL_NU numbers are used in turn, sample by sample, cyclically; then
 * pairs "slot value" that override parameters (slot in p). Hand-written;
 * compiled against the FMU's sources.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "model_config.h"

static int compare(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec * 1e9 + (double)t.tv_nsec;
}

int main(int argc, char **argv) {
    long n = argc > 1 ? atol(argv[1]) : 10000, k;
    int i, j;
    static double x[MODEL_NX > 0 ? MODEL_NX : 1], x_next[MODEL_NX > 0 ? MODEL_NX : 1];
    static double u[MODEL_NU > 0 ? MODEL_NU : 1], p[MODEL_NP > 0 ? MODEL_NP : 1];
    static double y[MODEL_NY > 0 ? MODEL_NY : 1], solution[MODEL_NS > 0 ? MODEL_NS : 1];
    static const double *arg[MODEL_SZ_ARG > 4 ? MODEL_SZ_ARG : 4];
    static double *res[MODEL_SZ_RES > 1 ? MODEL_SZ_RES : 1];
    static long long iw[MODEL_SZ_IW > 0 ? MODEL_SZ_IW : 1];
    static double w[MODEL_SZ_W > 0 ? MODEL_SZ_W : 1];
    double *times = malloc((size_t)n * sizeof(double)), checksum = 0.0;
    if (times == NULL || n < 1) return 1;
    for (i = 0; i < MODEL_N_VARS; i++) {
        if (VAR_KIND[i] == 0) p[VAR_INDEX[i]] = VAR_START[i];
        if (VAR_KIND[i] == 1) u[VAR_INDEX[i]] = VAR_START[i];
    }
    double *rows = NULL;
    long n_rows = 0;
    if (argc > 2 && strcmp(argv[2], "-") != 0) {
        FILE *file = fopen(argv[2], "r");
        double value;
        long count = 0, capacity = 1024;
        if (file == NULL) return 3;
        rows = malloc((size_t)capacity * sizeof(double));
        while (rows != NULL && fscanf(file, "%lf", &value) == 1) {
            if (count == capacity) {
                capacity *= 2;
                rows = realloc(rows, (size_t)capacity * sizeof(double));
                if (rows == NULL) break;
            }
            rows[count++] = value;
        }
        fclose(file);
        n_rows = MODEL_NU > 0 ? count / MODEL_NU : 0;
        if (rows == NULL || n_rows < 1) return 4;
    }
    for (i = 3; i + 1 < argc; i += 2) {
        long slot = atol(argv[i]);
        if (slot < 0 || slot >= MODEL_NP) return 2;
        p[slot] = atof(argv[i + 1]);
    }
    arg[0] = p;
    res[0] = x;
    MODEL_INITIAL(arg, res, iw, w, 0);
    for (k = 0; k < n; k++) {
        double start;
        if (n_rows > 0) memcpy(u, rows + (k % n_rows) * MODEL_NU, sizeof u);
        start = now_ns();
        arg[0] = x;
        arg[1] = u;
        arg[2] = p;
        for (j = 0; j < MODEL_N_SOLVES; j++) {
            for (i = 0; i < MODEL_SOLVE_SIZE[j]; i++) solution[MODEL_SOLVE_OFFSET[j] + i] = NAN;
            arg[0] = x;
            arg[1] = u;
            arg[2] = p;
            res[0] = solution + MODEL_SOLVE_OFFSET[j];
            (void)MODEL_SOLVES[j](arg, res, iw, w, 0);
        }
        arg[3] = solution; /* after the solves, which may use arg[3] as scratch */
        res[0] = y;
        MODEL_OUTPUT(arg, res, iw, w, 0);
        res[0] = x_next;
        MODEL_UPDATE(arg, res, iw, w, 0);
        memcpy(x, x_next, sizeof x);
        times[k] = now_ns() - start;
    }
    for (i = 0; i < MODEL_NX; i++) checksum += x[i]; /* keeps the work observable */
    for (i = 0; i < MODEL_NY; i++) checksum += y[i];
    qsort(times, (size_t)n, sizeof(double), compare);
    printf("%.1f %.1f %.1f %.17g\n", times[n / 2], times[n - 1], times[(long)(0.999 * (double)(n - 1))], checksum);
    free(times);
    free(rows);
    return 0;
}
