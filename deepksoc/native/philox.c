/* Standard normals from Philox4x32-10 (Salmon et al., SC 2011) by Box–Muller, for
 * deepksoc.philox, which holds the reference of every number computed here: the same integer
 * operations and the same IEEE double operations in the same order (+, −, ×, ÷, √ only;
 * built with -ffp-contract=off), so that this kernel and the reference agree bit for bit on
 * any CPU. The polynomial coefficients and constants come from Python (COEF). */
#include <stdint.h>
#include <string.h>
#include <math.h>

/* the lengths of the blocks of COEF: ln 2 high and low, √2, π/2, then the log series, cos, sin */
#define N_LOG 12
#define N_TRIG 13
const int64_t philox_coef_layout[3] = {4, N_LOG, N_TRIG};

#define PHILOX(c0, c1, c2, c3, k0, k1) do { \
    uint32_t _k0 = (k0), _k1 = (k1); \
    for (int _r = 0; _r < 10; _r++) { \
        uint64_t _p0 = (uint64_t)0xD2511F53u * c0, _p1 = (uint64_t)0xCD9E8D57u * c2; \
        uint32_t _n0 = (uint32_t)(_p1 >> 32) ^ c1 ^ _k0, _n2 = (uint32_t)(_p0 >> 32) ^ c3 ^ _k1; \
        c0 = _n0; c1 = (uint32_t)_p1; c2 = _n2; c3 = (uint32_t)_p0; \
        _k0 += 0x9E3779B9u; _k1 += 0xBB67AE85u; \
    } } while (0)

#define TWO53 (1.0 / 9007199254740992.0)

static inline double log01(double x, const double* restrict coef) {
    uint64_t bits;
    memcpy(&bits, &x, 8);
    int64_t e = (int64_t)(bits >> 52) - 1023;
    uint64_t mb = (bits & 0x000FFFFFFFFFFFFFull) | 0x3FF0000000000000ull;
    double m;
    memcpy(&m, &mb, 8);
    int64_t big = m > coef[2];
    m = big ? m * 0.5 : m;
    double ed = (double)(e + big);
    double s = (m - 1.0) / (m + 1.0), s2 = s * s;
    const double* c = coef + 4;
    double p = c[0];
    for (int i = 1; i < N_LOG; i++) p = p * s2 + c[i];
    return ed * coef[0] + (ed * coef[1] + 2.0 * s * p);
}

static inline void box_muller(uint32_t o0, uint32_t o1, uint32_t o2, uint32_t o3,
                              const double* restrict coef, double* z0, double* z1) {
    int64_t i1 = (int64_t)(((uint64_t)o0 << 21) ^ (o1 >> 11));
    int64_t i2 = (int64_t)(((uint64_t)o2 << 21) ^ (o3 >> 11));
    double u1 = ((double)i1 + 1.0) * TWO53;
    /* the angle 2π·i2/2^53: quarter turn i2 >> 51, its fraction in the low 51 bits */
    int64_t q = i2 >> 51;
    double a = (double)(i2 & 0x7FFFFFFFFFFFFll) * (4.0 * TWO53) * coef[3], a2 = a * a;
    const double* cc = coef + 4 + N_LOG;
    const double* sc = cc + N_TRIG;
    double c = cc[0], s = sc[0];
    for (int i = 1; i < N_TRIG; i++) {
        c = c * a2 + cc[i];
        s = s * a2 + sc[i];
    }
    s = s * a;
    double r = sqrt(-2.0 * log01(u1, coef));
    /* a quarter turn maps (cos, sin) to (−sin, cos): odd q swaps them, the signs follow q */
    double x = (q & 1) ? s : c, y = (q & 1) ? c : s;
    double sx = ((q + 1) & 2) ? -1.0 : 1.0, sy = (q & 2) ? -1.0 : 1.0;
    *z0 = r * (x * sx);
    *z1 = r * (y * sy);
}

/* out (t1 − t0, 2·pairs, B), row-major: columns [b0, b1) of steps [t0, t1) — seed b's vector
 * of step t is the pairs q = 0 … pairs − 1 of counter (t, q, stream, attempt) under key b. */
void philox_grid(const uint32_t* restrict klo, const uint32_t* restrict khi, int64_t B,
                 int64_t b0, int64_t b1, int64_t t0, int64_t t1, int64_t pairs, uint32_t stream,
                 uint32_t attempt, const double* restrict coef, double* restrict out) {
    for (int64_t t = t0; t < t1; t++)
        for (int64_t q = 0; q < pairs; q++) {
            double* restrict r0 = out + ((t - t0) * 2 * pairs + 2 * q) * B;
            double* restrict r1 = r0 + B;
#pragma GCC ivdep
            for (int64_t b = b0; b < b1; b++) {
                uint32_t c0 = (uint32_t)t, c1 = (uint32_t)q, c2 = stream, c3 = attempt;
                PHILOX(c0, c1, c2, c3, klo[b], khi[b]);
                box_muller(c0, c1, c2, c3, coef, r0 + b, r1 + b);
            }
        }
}

/* out (n, 2·pairs): entry i's vector at step t[i] under key i (the redraws of a truncation) */
void philox_at(const uint32_t* restrict klo, const uint32_t* restrict khi,
               const int64_t* restrict t, int64_t n, int64_t pairs, uint32_t stream,
               uint32_t attempt, const double* restrict coef, double* restrict out) {
    for (int64_t i = 0; i < n; i++)
        for (int64_t q = 0; q < pairs; q++) {
            uint32_t c0 = (uint32_t)t[i], c1 = (uint32_t)q, c2 = stream, c3 = attempt;
            PHILOX(c0, c1, c2, c3, klo[i], khi[i]);
            box_muller(c0, c1, c2, c3, coef, out + i * 2 * pairs + 2 * q,
                       out + i * 2 * pairs + 2 * q + 1);
        }
}

/* out (t1 − t0, rows, B, 2·H), row-major: seed b's step t as `rows` rows of 2·H numbers, row
 * i's pairs those of counters (t, i·H + j, stream, 0), j = 0 … H − 1 — the numbers of
 * philox_grid's vector of rows·H pairs, laid out for seeds b0 … b1 − 1 with the particles last
 * (the particle filter's layout: vectorised over a row's pairs, not over the seeds). */
void philox_rows(const uint32_t* restrict klo, const uint32_t* restrict khi, int64_t B,
                 int64_t b0, int64_t b1, int64_t t0, int64_t t1, int64_t rows, int64_t H,
                 uint32_t stream, const double* restrict coef, double* restrict out) {
    for (int64_t t = t0; t < t1; t++)
        for (int64_t i = 0; i < rows; i++)
            for (int64_t b = b0; b < b1; b++) {
                double* restrict row = out + (((t - t0) * rows + i) * B + b) * 2 * H;
                const uint32_t k0 = klo[b], k1 = khi[b];
#pragma GCC ivdep
                for (int64_t j = 0; j < H; j++) {
                    uint32_t c0 = (uint32_t)t, c1 = (uint32_t)(i * H + j), c2 = stream, c3 = 0u;
                    PHILOX(c0, c1, c2, c3, k0, k1);
                    double z0, z1;
                    box_muller(c0, c1, c2, c3, coef, &z0, &z1);
                    row[2 * j] = z0;
                    row[2 * j + 1] = z1;
                }
            }
}
