/*
 * The working data of one model instance, as a list of struct members.
 *
 * Apart from model_runtime.h so that a public header (the exported library's <prefix>.h)
 * can lay out its instance struct from plain numbers, without the model's configuration.
 * Treat the members as the runtime's: read them only through its functions.
 */
#ifndef MODEL_DATA_H
#define MODEL_DATA_H

/* C forbids empty arrays: a size of 0 gets one unused element. */
#define MODEL_DIM(n) ((n) > 0 ? (n) : 1)

/*
 * nx, nu, np, ny: state, inputs, parameters, outputs; ns: the solve stages' results together;
 * n_checks: conditions of the parameter check; sz_arg, sz_res, sz_iw, sz_w: CasADi work sizes.
 *   x, u, p    the arguments of every function (Integer parameters stored as doubles)
 *   y          the outputs, from the last model_outputs
 *   solution   s, the solve stages' results at x, u, p while `solved` is nonzero
 *   x_next     update's result before it is committed to x
 *   violated   the parameter check's result, one entry per condition
 *   arg, res, iw, w  CasADi's argument, result and work arrays; arg[0..3] hold x, u, p, s
 */
#define MODEL_DATA_FIELDS(nx, nu, np, ny, ns, n_checks, sz_arg, sz_res, sz_iw, sz_w) \
    double x[MODEL_DIM(nx)];                                                       \
    double u[MODEL_DIM(nu)];                                                       \
    double p[MODEL_DIM(np)];                                                       \
    double y[MODEL_DIM(ny)];                                                       \
    double solution[MODEL_DIM(ns)];                                                \
    double x_next[MODEL_DIM(nx)];                                                  \
    double violated[MODEL_DIM(n_checks)];                                          \
    const double *arg[(sz_arg) > 4 ? (sz_arg) : 4];                                \
    double *res[MODEL_DIM(sz_res)];                                                \
    long long int iw[MODEL_DIM(sz_iw)];                                            \
    double w[MODEL_DIM(sz_w)];                                                     \
    int solved;

#endif
