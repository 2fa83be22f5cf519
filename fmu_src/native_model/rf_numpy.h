/* numpy's rounding in C: the few sums through which regionform computes the region objectives
 * (eq. 3) and distances, in numpy's order, so that the C results agree with the Python library
 * bit for bit. Header-only (static inline); private to rf_geometry.c and rf_distance.c.
 *
 * Where the Python code goes through numpy's BLAS (matmul, 1-D dot, the norm of one vector),
 * OpenBLAS on x86-64 sums the products with fused multiply-adds, one after the other; the C99
 * fma() gives that rounding whatever the compiler's contraction setting (-ffp-contract=off
 * included). Elementwise numpy (norms along an axis, einsum) is plain arithmetic. */
#ifndef RF_NUMPY_H
#define RF_NUMPY_H

#include <math.h>

/* np.linalg.norm(v, axis=-1) of 2-vectors: sqrt of the plain sum of squares */
static inline double rf_norm2(double x, double y)
{
    return sqrt(x * x + y * y);
}

/* a @ b of 2-vectors, one row times one column of a matmul (BLAS) */
static inline double rf_blas_dot2(double a0, double a1, double b0, double b1)
{
    return fma(a1, b1, a0 * b0);
}

/* np.linalg.norm(v) of one 2-vector: sqrt(v @ v) */
static inline double rf_blas_norm2(double x, double y)
{
    return sqrt(rf_blas_dot2(x, y, x, y));
}

/* regions._rotate for one point: p @ [[c, s], [-s, c]] (a BLAS matmul) */
static inline void rf_blas_rotate(const double p[2], double c, double s, double out[2])
{
    out[0] = rf_blas_dot2(p[0], p[1], c, -s);
    out[1] = rf_blas_dot2(p[0], p[1], s, c);
}

/* np.dot(a, b) of n <= 8 entries (BLAS ddot) */
static inline double rf_blas_dot(int n, const double *a, const double *b)
{
    double sum = 0.0;
    int k;
    for (k = 0; k < n; ++k) sum = fma(a[k], b[k], sum);
    return sum;
}

/* np.sum of n <= 8 entries: one accumulator below 8 entries, numpy's pairwise tree at 8 */
static inline double rf_numpy_sum(int n, const double *a)
{
    double sum = -0.0;
    int k;
    if (n == 8) return ((a[0] + a[1]) + (a[2] + a[3])) + ((a[4] + a[5]) + (a[6] + a[7]));
    for (k = 0; k < n; ++k) sum += a[k];
    return sum;
}

#endif
