/*
 * Cost of the libm functions the SEA plant's generated C calls: nanoseconds per call of tanh, sincos, sin, cos
 * and exp, each over N arguments spread over a plant's range (angles within +-1.5 rad, friction ratios
 * v / v_s within +-20, exponents within [-1, 0]), the median of 7 passes. One line per function: "name ns".
 * Hand-written; compiled by orchestration/paper/bench.py with the FMUs' flags.
 */
#define _GNU_SOURCE
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#define PASSES 7

static double now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return 1e9 * (double)t.tv_sec + (double)t.tv_nsec;
}

static int compare(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static volatile double sink;

/* The median over PASSES of the ns per call of kind (0 tanh, 1 sincos, 2 sin, 3 cos, 4 exp) on x[0..n). */
static double time_kind(int kind, const double *x, long n) {
    double passes[PASSES];
    for (int p = 0; p < PASSES; ++p) {
        double sum = 0.0, s, c;
        double start = now_ns();
        for (long i = 0; i < n; ++i) {
            switch (kind) {
            case 0: sum += tanh(20.0 * x[i]); break;
            case 1: sincos(1.5 * x[i], &s, &c); sum += s + c; break;
            case 2: sum += sin(1.5 * x[i]); break;
            case 3: sum += cos(1.5 * x[i]); break;
            default: sum += exp(0.5 * (x[i] - 1.0)); break;
            }
        }
        passes[p] = (now_ns() - start) / (double)n;
        sink = sum;
    }
    qsort(passes, PASSES, sizeof passes[0], compare);
    return passes[PASSES / 2];
}

int main(int argc, char **argv) {
    long n = argc > 1 ? atol(argv[1]) : 200000;
    if (n < 1)
        return 2;
    double *x = malloc((size_t)n * sizeof *x);
    if (!x)
        return 2;
    for (long i = 0; i < n; ++i)  /* spread over [-1, 1), in an order the branch predictor cannot learn */
        x[i] = 2.0 * (double)((i * 7919L) % n) / (double)n - 1.0;
    const char *names[] = {"tanh", "sincos", "sin", "cos", "exp"};
    for (int kind = 0; kind < 5; ++kind)
        printf("%s %.3f\n", names[kind], time_kind(kind, x, n));
    free(x);
    return 0;
}
