/* animz native kernels: the hot loops of chunk decoding (and encoding), fused.
 *
 * Plain C99 with no Python API, loaded with ctypes (stages/native.py). Every kernel computes
 * exactly what the numpy reference path computes (same integer arithmetic, one IEEE double
 * multiply then a round to float32), so files decode to the same bytes with or without it;
 * tests/test_native.py checks that on random inputs.
 */
#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#if defined(__LZCNT__) || defined(__AVX2__)
#include <immintrin.h>  /* lzcnt, AVX2: where the build targets them (-march=native) */
#endif

#include "native.h"  /* the contract of every export */

#define DECODE_GROUP 16  /* inter frames whose residuals are unpacked together ... */
#define GROUP_BUDGET (INT64_C(4) << 20)  /* ... within this many bytes (V x 3 int64 per frame): a
                                          * large mesh's group stays in cache and in freed heap */
#define AFFINE_GROUP 4  /* the same for affine chunks, whose frames are made one after another */
#define BLOCK 256  /* vertices per tile: a tile's frames stay in cache between axes */
#define TILE 64    /* vertices per tile of a decode group (TILE x group x 3 int64 in L1) */

/* Codes passed by stages/native.py: the index of the name in stages/layout.py AXES and in
 * stages/spatial.py MODES (defined there once). */
enum { AXES_FVA = 0, AXES_AVF = 1, AXES_AFV = 2 };
enum { SPATIAL_NONE = 0, SPATIAL_PARENT = 1, SPATIAL_MEAN = 2 };

static inline int64_t unzigzag(uint64_t c) { return (int64_t)(c >> 1) ^ -(int64_t)(c & 1); }

static const double RECIPROCAL[64] = {
    0, 1.0/1, 1.0/2, 1.0/3, 1.0/4, 1.0/5, 1.0/6, 1.0/7, 1.0/8, 1.0/9, 1.0/10, 1.0/11, 1.0/12, 1.0/13,
    1.0/14, 1.0/15, 1.0/16, 1.0/17, 1.0/18, 1.0/19, 1.0/20, 1.0/21, 1.0/22, 1.0/23, 1.0/24, 1.0/25,
    1.0/26, 1.0/27, 1.0/28, 1.0/29, 1.0/30, 1.0/31, 1.0/32, 1.0/33, 1.0/34, 1.0/35, 1.0/36, 1.0/37,
    1.0/38, 1.0/39, 1.0/40, 1.0/41, 1.0/42, 1.0/43, 1.0/44, 1.0/45, 1.0/46, 1.0/47, 1.0/48, 1.0/49,
    1.0/50, 1.0/51, 1.0/52, 1.0/53, 1.0/54, 1.0/55, 1.0/56, 1.0/57, 1.0/58, 1.0/59, 1.0/60, 1.0/61,
    1.0/62, 1.0/63};

#define FAST_DIV_LIMIT (INT64_C(1) << 40)

static inline int64_t floor_div(int64_t n, int64_t d) {  /* d > 0, as numpy's floor_divide */
    if (n > -FAST_DIV_LIMIT && n < FAST_DIV_LIMIT) {
        /* a float64 quotient (by a reciprocal) is within one of the floor here, and much faster
         * than idiv; the two checks make it exact */
        int64_t q = (int64_t)floor((double)n * (d < 64 ? RECIPROCAL[d] : 1.0 / (double)d));
        if (q * d > n) q--;
        else if ((q + 1) * d <= n) q++;
        return q;
    }
    int64_t q = n / d;
    return (n % d != 0 && n < 0) ? q - 1 : q;
}

/* Stream strides of (frame, stream vertex, axis) for a layout of `frames` x `vertices` x 3. */
static void layout_strides(int axes, int64_t frames, int64_t vertices,
                           int64_t *s_f, int64_t *s_v, int64_t *s_a) {
    if (axes == AXES_FVA) { *s_f = 3 * vertices; *s_a = vertices; *s_v = 1; }
    else if (axes == AXES_AVF) { *s_a = vertices * frames; *s_v = frames; *s_f = 1; }
    else { *s_a = frames * vertices; *s_f = vertices; *s_v = 1; }
}

static inline uint64_t read_code(const uint8_t *planes, int64_t width, int64_t count, int64_t i) {
    uint64_t c = 0;
    for (int64_t b = 0; b < width; b++) c |= (uint64_t)planes[b * count + i] << (8 * b);
    return c;
}


/* Byte planes (width x count, count = frames*vertices*3, stream order of the layout) ->
 * residuals[f - f0][v][a] (int64, vertex order of the mesh) for frames f0..f1-1, tile by tile. */
static void planes_to_residuals(const uint8_t *planes, int64_t width, int64_t frames,
                                int64_t vertices, int axes, int forest_order,
                                const int64_t *order, int64_t f0, int64_t f1, int64_t *out) {
    int64_t count = frames * vertices * 3, s_f, s_v, s_a;
    layout_strides(axes, frames, vertices, &s_f, &s_v, &s_a);
    for (int64_t p0 = 0; p0 < vertices; p0 += BLOCK) {
        int64_t p1 = p0 + BLOCK < vertices ? p0 + BLOCK : vertices;
        for (int64_t a = 0; a < 3; a++)
            for (int64_t p = p0; p < p1; p++) {
                int64_t v = forest_order ? order[p] : p, base = a * s_a + p * s_v;
                int64_t *dst = out + v * 3 + a;
                for (int64_t f = f0; f < f1; f++)
                    dst[(f - f0) * vertices * 3] = unzigzag(read_code(planes, width, count, base + f * s_f));
            }
    }
}

/* A lattice value as float32 points (UniformQuantizer.decode); in a frame coded against an
 * earlier one (animz.reference, `ref` that frame's points, else NULL), plus that point's
 * lattice value as animz_quantize computes it. */
static inline float dequantize(int64_t q, const float *ref, int64_t j, double step) {
    if (ref) {
        /* rint(x / step) by a multiply where x * (1 / step) is within a quarter of an integer:
         * the quotient (within 3 ulps of it, |x / step| < 2^40) rounds to the same one. Points
         * decoded on the lattice lie on it: the divide is the rare case. */
        double x = (double)ref[j], t = x * (1.0 / step), n = rint(t);
        q += fabs(t - n) < 0.25 ? (int64_t)n : (int64_t)rint(x / step);
    }
    return (float)((double)q * step);
}

/* Spatial mode none: vertices are independent, so each (vertex, axis) runs through time on
 * its own: residual, temporal sum, dequantisation and store in one pass, no buffer. */
static void decode_independent(const uint8_t *planes, int64_t width, int64_t frames,
                               int64_t vertices, int axes, int forest_order, const int64_t *order,
                               int temporal_order, const int64_t *key, int64_t upto,
                               double step, float *const *out_rows, int64_t *out_lattice,
                               const float *const *ref_rows) {
    int64_t count = frames * vertices * 3, n = vertices * 3, s_f, s_v, s_a;
    layout_strides(axes, frames, vertices, &s_f, &s_v, &s_a);
    for (int64_t p0 = 0; p0 < vertices; p0 += BLOCK) {
        int64_t p1 = p0 + BLOCK < vertices ? p0 + BLOCK : vertices;
        for (int64_t a = 0; a < 3; a++)
            for (int64_t p = p0; p < p1; p++) {
                int64_t v = forest_order ? order[p] : p, base = a * s_a + p * s_v, j = v * 3 + a;
                int64_t pos = key[j], vel = 0;
                if (out_rows && !ref_rows) {  /* the loops apart: no test in the plain one */
                    out_rows[0][j] = (float)((double)pos * step);
                    for (int64_t f = 0; f < upto; f++) {
                        int64_t r = unzigzag(read_code(planes, width, count, base + f * s_f));
                        if (temporal_order == 2) { vel += r; pos += vel; } else pos += r;
                        out_rows[f + 1][j] = (float)((double)pos * step);
                    }
                } else if (out_rows) {
                    out_rows[0][j] = dequantize(pos, ref_rows[0], j, step);
                    for (int64_t f = 0; f < upto; f++) {
                        int64_t r = unzigzag(read_code(planes, width, count, base + f * s_f));
                        if (temporal_order == 2) { vel += r; pos += vel; } else pos += r;
                        out_rows[f + 1][j] = dequantize(pos, ref_rows[f + 1], j, step);
                    }
                } else {
                    int64_t *o = out_lattice + j;
                    o[0] = pos;
                    for (int64_t f = 0; f < upto; f++) {
                        int64_t r = unzigzag(read_code(planes, width, count, base + f * s_f));
                        if (temporal_order == 2) { vel += r; pos += vel; } else pos += r;
                        o[(f + 1) * n] = pos;
                    }
                }
            }
    }
}

/* Undo the spatial prediction of one frame in place (vertices in forest order: every
 * vertex's parent and earlier neighbours come before it). */
static void undo_spatial(int64_t *x, int64_t vertices, int spatial, const int64_t *order,
                         const int64_t *parent, const int64_t *nb_ptr, const int64_t *nb_idx) {
    if (spatial == SPATIAL_PARENT) {
        for (int64_t p = 0; p < vertices; p++) {
            int64_t v = order[p], u = parent[v];
            if (u >= 0) { x[3 * v] += x[3 * u]; x[3 * v + 1] += x[3 * u + 1]; x[3 * v + 2] += x[3 * u + 2]; }
        }
    } else if (spatial == SPATIAL_MEAN) {
        for (int64_t p = 0; p < vertices; p++) {
            int64_t v = order[p], lo = nb_ptr[v], hi = nb_ptr[v + 1], c = hi - lo;
            if (c == 0) continue;
            int64_t s0 = 0, s1 = 0, s2 = 0;
            for (int64_t k = lo; k < hi; k++) {
                int64_t u = nb_idx[k];
                s0 += x[3 * u]; s1 += x[3 * u + 1]; s2 += x[3 * u + 2];
            }
            x[3 * v] += floor_div(s0 + c / 2, c);
            x[3 * v + 1] += floor_div(s1 + c / 2, c);
            x[3 * v + 2] += floor_div(s2 + c / 2, c);
        }
    }
}

/* Inter frames of a chunk: byte planes -> frames 0..upto (frame 0 is the keyframe `key`).
 * Output either float32 points (lattice * step, rounded to float32) into out_rows (upto + 1
 * pointers, one V x 3 frame each: frames may be separate arrays), or lattice values into
 * out_lattice ((upto + 1) x V x 3).
 * Returns 0, or -1 when memory runs out. */
static int decode_frames(const uint8_t *planes, int64_t width, int64_t frames, int64_t vertices,
                         int32_t axes, int32_t forest_order, const int64_t *order,
                         int32_t spatial, const int64_t *parent, const int64_t *nb_ptr,
                         const int64_t *nb_idx, int32_t temporal_order, const int64_t *key,
                         int64_t upto, double step, float *const *out_rows, int64_t *out_lattice,
                         int last_only, const float *const *ref_rows);

int animz_decode_inter_points(const uint8_t *planes, int64_t width, int64_t frames, int64_t vertices,
                              int32_t axes, int32_t forest_order, const int64_t *order,
                              int32_t spatial, const int64_t *parent, const int64_t *nb_ptr,
                              const int64_t *nb_idx, int32_t temporal_order, const int64_t *key,
                              int64_t upto, double step, float *const *out_rows) {
    return decode_frames(planes, width, frames, vertices, axes, forest_order, order, spatial, parent,
                         nb_ptr, nb_idx, temporal_order, key, upto, step, out_rows, NULL, 0, NULL);
}

/* animz_decode_inter_points for a chunk coded against earlier frames (animz.reference):
 * ref_rows, upto + 1 pointers, the points each output frame is coded against. */
int animz_decode_inter_referenced(const uint8_t *planes, int64_t width, int64_t frames, int64_t vertices,
                                  int32_t axes, int32_t forest_order, const int64_t *order,
                                  int32_t spatial, const int64_t *parent, const int64_t *nb_ptr,
                                  const int64_t *nb_idx, int32_t temporal_order, const int64_t *key,
                                  int64_t upto, double step, float *const *out_rows,
                                  const float *const *ref_rows) {
    return decode_frames(planes, width, frames, vertices, axes, forest_order, order, spatial, parent,
                         nb_ptr, nb_idx, temporal_order, key, upto, step, out_rows, NULL, 0, ref_rows);
}

int animz_decode_inter_lattice(const uint8_t *planes, int64_t width, int64_t frames, int64_t vertices,
                               int32_t axes, int32_t forest_order, const int64_t *order,
                               int32_t spatial, const int64_t *parent, const int64_t *nb_ptr,
                               const int64_t *nb_idx, int32_t temporal_order, const int64_t *key,
                               int64_t upto, int64_t *out_lattice) {
    return decode_frames(planes, width, frames, vertices, axes, forest_order, order, spatial, parent,
                         nb_ptr, nb_idx, temporal_order, key, upto, 0.0, NULL, out_lattice, 0, NULL);
}

/* Residuals of frames f0..f0+g_count-1 as x[v][g][a]: a group's frames of one vertex are
 * contiguous, so the spatial undo walks each neighbour list once for the whole group. */
static void planes_to_group(const uint8_t *planes, int64_t width, int64_t frames, int64_t vertices,
                            int axes, int forest_order, const int64_t *order, int64_t f0,
                            int64_t g_count, int64_t *x) {
    int64_t count = frames * vertices * 3, s_f, s_v, s_a;
    layout_strides(axes, frames, vertices, &s_f, &s_v, &s_a);
    if (width == 1 && s_v == 1) {  /* fva, afv: rows of consecutive vertices; in tiles of
                                      * TILE vertices, so the group rows written stay in cache */
        for (int64_t p0 = 0; p0 < vertices; p0 += TILE) {
            int64_t p1 = p0 + TILE < vertices ? p0 + TILE : vertices;
            for (int64_t a = 0; a < 3; a++)
                for (int64_t g = 0; g < g_count; g++) {
                    const uint8_t *row = planes + a * s_a + (f0 + g) * s_f;
                    for (int64_t p = p0; p < p1; p++) {
                        int64_t v = forest_order ? order[p] : p;
                        uint8_t c = row[p];
                        x[v * g_count * 3 + 3 * g + a] = (int64_t)(c >> 1) ^ -(int64_t)(c & 1);
                    }
                }
        }
        return;
    }
    for (int64_t p = 0; p < vertices; p++) {  /* a vertex's group is written whole, once */
        int64_t v = forest_order ? order[p] : p;
        for (int64_t a = 0; a < 3; a++) {
            int64_t base = a * s_a + p * s_v + f0 * s_f;
            int64_t *dst = x + v * g_count * 3 + a;
            if (width == 1)  /* the common case: one byte per code */
                for (int64_t g = 0; g < g_count; g++) {
                    uint8_t c = planes[base + g * s_f];
                    dst[3 * g] = (int64_t)(c >> 1) ^ -(int64_t)(c & 1);
                }
            else
                for (int64_t g = 0; g < g_count; g++)
                    dst[3 * g] = unzigzag(read_code(planes, width, count, base + g * s_f));
        }
    }
}

/* undo_spatial for a group: m = 3 * g_count values per vertex. */
static void undo_spatial_group(int64_t *x, int64_t m, int64_t vertices, int spatial,
                               const int64_t *order, const int64_t *parent,
                               const int64_t *nb_ptr, const int64_t *nb_idx, int64_t *total) {
    for (int64_t p = 0; p < vertices; p++) {
        int64_t v = order[p];
        int64_t *xv = x + v * m;
        if (spatial == SPATIAL_PARENT) {
            int64_t u = parent[v];
            if (u < 0) continue;
            const int64_t *xu = x + u * m;
            for (int64_t k = 0; k < m; k++) xv[k] += xu[k];
        } else {
            int64_t lo = nb_ptr[v], hi = nb_ptr[v + 1], c = hi - lo;
            if (c == 0) continue;
            for (int64_t k = 0; k < m; k++) total[k] = 0;
            for (int64_t i = lo; i < hi; i++) {
                const int64_t *xu = x + nb_idx[i] * m;
                for (int64_t k = 0; k < m; k++) total[k] += xu[k];
            }
            int fits = 1;  /* then one float64 multiply by the reciprocal is within one of the
                              floor, and the two branch-free corrections make it exact */
            for (int64_t k = 0; k < m; k++) fits &= total[k] > -FAST_DIV_LIMIT && total[k] < FAST_DIV_LIMIT;
            if (fits && c < 64) {
                double r = RECIPROCAL[c];
                for (int64_t k = 0; k < m; k++) {
                    /* floor as truncation then a step down for negative fractions: the same
                     * value as floor(), and unlike floor() (under -std=c99) it vectorises */
                    int64_t t = total[k] + c / 2;
                    double quotient = (double)t * r;
                    int64_t q = (int64_t)quotient;
                    q -= (double)q > quotient;
                    q -= q * c > t;
                    q += (q + 1) * c <= t;
                    xv[k] += q;
                }
            } else {
                for (int64_t k = 0; k < m; k++) xv[k] += floor_div(total[k] + c / 2, c);
            }
        }
    }
}

/* Frames 0..upto into out (or, with last_only, frame upto alone into a one-frame out);
 * ref_rows (or NULL): per output frame, the points it is coded against (animz.reference). */
static int decode_frames(const uint8_t *planes, int64_t width, int64_t frames, int64_t vertices,
                         int32_t axes, int32_t forest_order, const int64_t *order,
                         int32_t spatial, const int64_t *parent, const int64_t *nb_ptr,
                         const int64_t *nb_idx, int32_t temporal_order, const int64_t *key,
                         int64_t upto, double step, float *const *out_rows, int64_t *out_lattice,
                         int last_only, const float *const *ref_rows) {
    int64_t n = vertices * 3;
    if (spatial == SPATIAL_NONE && !last_only) {
        decode_independent(planes, width, frames, vertices, axes, forest_order, order,
                           temporal_order, key, upto, step, out_rows, out_lattice, ref_rows);
        return 0;
    }
    int64_t group = DECODE_GROUP < upto ? DECODE_GROUP : (upto > 0 ? upto : 1);
    int64_t fits = GROUP_BUDGET / (int64_t)sizeof(int64_t) / (n > 0 ? n : 1);  /* huge meshes: smaller groups */
    if (group > fits) group = fits > 1 ? fits : 1;
    int64_t *x = malloc(sizeof(int64_t) * (size_t)(n > 0 ? group * n : 1));
    int64_t *pos = malloc(sizeof(int64_t) * (size_t)(n > 0 ? n : 1));
    int64_t *vel = calloc((size_t)(n > 0 ? n : 1), sizeof(int64_t));
    int64_t total[3 * DECODE_GROUP];
    if (!x || !pos || !vel) { free(x); free(pos); free(vel); return ANIMZ_E_NOMEM; }
    memcpy(pos, key, sizeof(int64_t) * (size_t)n);
    if (!last_only || upto == 0) {
        if (out_rows)
            for (int64_t j = 0; j < n; j++) out_rows[0][j] = dequantize(pos[j], ref_rows ? ref_rows[0] : NULL, j, step);
        else if (out_lattice) memcpy(out_lattice, pos, sizeof(int64_t) * (size_t)n);
    }
    for (int64_t f0 = 0; f0 < upto; f0 += group) {
        int64_t g_count = f0 + group < upto ? group : upto - f0, m = 3 * g_count;
        planes_to_group(planes, width, frames, vertices, axes, forest_order, order, f0, g_count, x);
        if (spatial != SPATIAL_NONE)
            undo_spatial_group(x, m, vertices, spatial, order, parent, nb_ptr, nb_idx, total);
        if (!last_only && out_rows) {  /* every frame to points: the sums stay in registers */
            float *rows[DECODE_GROUP];
            const float *refs[DECODE_GROUP];
            for (int64_t g = 0; g < g_count; g++) {
                rows[g] = out_rows[f0 + g + 1];
                refs[g] = ref_rows ? ref_rows[f0 + g + 1] : NULL;
            }
            for (int64_t v = 0; v < vertices; v++) {
                const int64_t *xv = x + v * m;
                int64_t *pv = pos + 3 * v, *vv = vel + 3 * v;
                int64_t p0 = pv[0], p1 = pv[1], p2 = pv[2], w0 = vv[0], w1 = vv[1], w2 = vv[2];
                for (int64_t g = 0; g < g_count; g++) {
                    if (temporal_order == 2) {
                        w0 += xv[3 * g]; w1 += xv[3 * g + 1]; w2 += xv[3 * g + 2];
                        p0 += w0; p1 += w1; p2 += w2;
                    } else {
                        p0 += xv[3 * g]; p1 += xv[3 * g + 1]; p2 += xv[3 * g + 2];
                    }
                    float *row = rows[g] + 3 * v;
                    if (!ref_rows) {  /* the plain case first: no per-value test */
                        row[0] = (float)((double)p0 * step);
                        row[1] = (float)((double)p1 * step);
                        row[2] = (float)((double)p2 * step);
                    } else {
                        row[0] = dequantize(p0, refs[g], 3 * v, step);
                        row[1] = dequantize(p1, refs[g], 3 * v + 1, step);
                        row[2] = dequantize(p2, refs[g], 3 * v + 2, step);
                    }
                }
                pv[0] = p0; pv[1] = p1; pv[2] = p2; vv[0] = w0; vv[1] = w1; vv[2] = w2;
            }
            continue;
        }
        for (int64_t v = 0; v < vertices; v++) {
            const int64_t *xv = x + v * m;
            for (int64_t g = 0; g < g_count; g++) {
                int64_t f = f0 + g + 1;  /* output frame */
                int write = !last_only || f == upto;
                int64_t at = (last_only ? 0 : f * n) + 3 * v;
                float *row = out_rows ? out_rows[last_only ? 0 : f] + 3 * v : NULL;
                const float *ref = ref_rows ? ref_rows[last_only ? 0 : f] : NULL;
                for (int a = 0; a < 3; a++) {
                    int64_t j = 3 * v + a;
                    if (temporal_order == 2) { vel[j] += xv[3 * g + a]; pos[j] += vel[j]; }
                    else pos[j] += xv[3 * g + a];
                    if (write) {
                        if (row) row[a] = dequantize(pos[j], ref, j, step);
                        else out_lattice[at + a] = pos[j];
                    }
                }
            }
        }
    }
    free(x); free(pos); free(vel);
    return 0;
}

/* The keyframe: its stream's byte planes (one frame in the chunk's layout) -> lattice (V x 3):
 * TreeDeltaIntra undone (roots summed in order, then each vertex = parent + residual, in
 * forest order), in place in out. Returns ANIMZ_OK (it needs no scratch memory). */
int animz_decode_key(const uint8_t *planes, int64_t width, int64_t vertices, int32_t axes,
                     int32_t forest_order, const int64_t *order, const int64_t *parent,
                     int64_t root_count, int64_t *out) {
    /* the residuals go straight into out, then are summed there in forest order (a parent
     * is final before its children read it): no scratch buffer to fault in */
    planes_to_residuals(planes, width, 1, vertices, axes, forest_order, order, 0, 1, out);
    int64_t s0 = 0, s1 = 0, s2 = 0;
    for (int64_t k = 0; k < root_count; k++) {  /* order starts with the roots */
        int64_t v = order[k];
        s0 += out[3 * v]; s1 += out[3 * v + 1]; s2 += out[3 * v + 2];
        out[3 * v] = s0; out[3 * v + 1] = s1; out[3 * v + 2] = s2;
    }
    for (int64_t p = root_count; p < vertices; p++) {
        int64_t v = order[p], u = parent[v];
        for (int a = 0; a < 3; a++) out[3 * v + a] += out[3 * u + a];
    }
    return 0;
}

/* Where one frame's summed residuals go: into sum (V x 3) for the spatial undo, or with sum
 * NULL (nothing to undo, or undone) key + sum into points (times step, float32) or lattice. */
typedef struct {
    int64_t *sum; const int64_t *key; double step; float *points; int64_t *lattice;
    const float *ref;  /* the points the frame is coded against (animz.reference), or NULL */
} sums_t;

static inline void put_sum(const sums_t *to, int64_t j, int64_t acc) {
    if (to->sum) to->sum[j] = acc;
    else if (to->points) to->points[j] = dequantize(to->key[j] + acc, to->ref, j, to->step);
    else to->lattice[j] = to->key[j] + acc;
}

/* sum[v][a] = sum over inter frames f < target of w_f * residual_f[v][a] (w_f = 1, or
 * target - f for order 2), put where `to` says, for layouts whose vertices are consecutive
 * (fva, afv): one row of `vertices` codes per (frame, axis), added into a per-axis
 * accumulator. Modulo 2^64, so in any order the same as the per-vertex sums. Returns -1
 * when memory runs out. */
static int sum_rows(const uint8_t *planes, int64_t width, int64_t count, int64_t vertices,
                    int64_t s_f, int64_t s_a, int forest_order, const int64_t *order,
                    int temporal_order, int64_t target, const sums_t *to) {
    int narrow = width == 1 && temporal_order != 2;
    int64_t *acc = calloc((size_t)(vertices > 0 ? vertices : 1), sizeof(int64_t));
    int16_t *acc16 = narrow ? malloc(sizeof(int16_t) * (size_t)(vertices > 0 ? vertices : 1)) : NULL;
    if (!acc || (narrow && !acc16)) { free(acc); free(acc16); return ANIMZ_E_NOMEM; }
    for (int64_t a = 0; a < 3; a++) {
        memset(acc, 0, sizeof(int64_t) * (size_t)vertices);
        /* one-byte codes, weight 1: summed in 16 bits (a quarter of the accumulator stays in
         * cache), 255 frames at a time (|residual| <= 128: no overflow), then into acc */
        for (int64_t f0 = 0; narrow && f0 < target; f0 += 255) {
            int64_t f1 = f0 + 255 < target ? f0 + 255 : target;
            memset(acc16, 0, sizeof(int16_t) * (size_t)vertices);
            for (int64_t f = f0; f < f1; f++) {
                const uint8_t *row = planes + a * s_a + f * s_f;
                for (int64_t p = 0; p < vertices; p++) acc16[p] += (int16_t)((row[p] >> 1) ^ -(row[p] & 1));
            }
            for (int64_t p = 0; p < vertices; p++) acc[p] += acc16[p];
        }
        for (int64_t f = 0; !narrow && f < target; f++) {
            int64_t base = a * s_a + f * s_f, w = temporal_order == 2 ? target - f : 1;
            if (width == 1 && w == 1) {
                const uint8_t *row = planes + base;
                for (int64_t p = 0; p < vertices; p++) acc[p] += (int64_t)(row[p] >> 1) ^ -(int64_t)(row[p] & 1);
            } else
                for (int64_t p = 0; p < vertices; p++) acc[p] += w * unzigzag(read_code(planes, width, count, base + p));
        }
        for (int64_t p = 0; p < vertices; p++) put_sum(to, 3 * (forest_order ? order[p] : p) + a, acc[p]);
    }
    free(acc);
    free(acc16);
    return 0;
}

/* One frame of a chunk, `target` (1..frames), without the frames before it. For spatial modes
 * none and parent the spatial undo is linear (a sum along the forest), and so is the temporal
 * sum: frame j = key + undo(sum over inter frames f < j of w_f * residual_f), w_f = 1 for
 * order 1 and j - f for order 2 (integer arithmetic modulo 2^64, so exact). The mean mode
 * rounds, so it runs frame by frame and keeps only the last. Output as animz_decode_inter,
 * one frame. Returns 0, or -1 when memory runs out. */
static int decode_frame(const uint8_t *planes, int64_t width, int64_t frames, int64_t vertices,
                        int32_t axes, int32_t forest_order, const int64_t *order,
                        int32_t spatial, const int64_t *parent, const int64_t *nb_ptr,
                        const int64_t *nb_idx, int32_t temporal_order, const int64_t *key,
                        int64_t target, double step, float *out_points, int64_t *out_lattice,
                        const float *ref_points) {
    int64_t n = vertices * 3, count = frames * n, s_f, s_v, s_a;
    if (spatial == SPATIAL_MEAN)  /* rounding is not linear: frame by frame, keep the last */
        return decode_frames(planes, width, frames, vertices, axes, forest_order, order, spatial, parent,
                             nb_ptr, nb_idx, temporal_order, key, target, step,
                             out_points ? &out_points : NULL, out_lattice, 1, ref_points ? &ref_points : NULL);
    /* no spatial prediction: the sums go straight out (no V x 3 buffer to fault in) */
    int64_t *sum = spatial == SPATIAL_NONE ? NULL : calloc((size_t)(n > 0 ? n : 1), sizeof(int64_t));
    if (spatial != SPATIAL_NONE && !sum) return ANIMZ_E_NOMEM;
    sums_t to = {sum, key, step, out_points, out_lattice, ref_points};
    layout_strides(axes, frames, vertices, &s_f, &s_v, &s_a);
    if (s_v == 1) {  /* frames are rows of consecutive vertices: sum row by row, vectorised */
        if (sum_rows(planes, width, count, vertices, s_f, s_a, forest_order, order, temporal_order, target, &to)) {
            free(sum);
            return ANIMZ_E_NOMEM;
        }
    } else for (int64_t p0 = 0; p0 < vertices; p0 += BLOCK) {
        int64_t p1 = p0 + BLOCK < vertices ? p0 + BLOCK : vertices;
        for (int64_t a = 0; a < 3; a++)
            for (int64_t p = p0; p < p1; p++) {
                int64_t v = forest_order ? order[p] : p, base = a * s_a + p * s_v, acc = 0;
                if (temporal_order == 2)
                    for (int64_t f = 0; f < target; f++)
                        acc += (target - f) * unzigzag(read_code(planes, width, count, base + f * s_f));
                else if (width == 1 && s_f == 1) {  /* the common case, a run of bytes: vectorises */
                    const uint8_t *run = planes + base;
                    for (int64_t f = 0; f < target; f++) acc += (int64_t)(run[f] >> 1) ^ -(int64_t)(run[f] & 1);
                } else
                    for (int64_t f = 0; f < target; f++)
                        acc += unzigzag(read_code(planes, width, count, base + f * s_f));
                put_sum(&to, 3 * v + a, acc);
            }
    }
    if (!sum)
        return 0;
    undo_spatial(sum, vertices, spatial, order, parent, nb_ptr, nb_idx);
    sums_t out = {NULL, key, step, out_points, out_lattice, ref_points};  /* undone: key + sum, as above */
    for (int64_t j = 0; j < n; j++) put_sum(&out, j, sum[j]);
    free(sum);
    return 0;
}

int animz_decode_frame_points(const uint8_t *planes, int64_t width, int64_t frames, int64_t vertices,
                              int32_t axes, int32_t forest_order, const int64_t *order,
                              int32_t spatial, const int64_t *parent, const int64_t *nb_ptr,
                              const int64_t *nb_idx, int32_t temporal_order, const int64_t *key,
                              int64_t target, double step, float *out_points) {
    return decode_frame(planes, width, frames, vertices, axes, forest_order, order, spatial, parent,
                        nb_ptr, nb_idx, temporal_order, key, target, step, out_points, NULL, NULL);
}

/* animz_decode_frame_points for a chunk coded against earlier frames (animz.reference):
 * ref_points, the points frame `target` is coded against. */
int animz_decode_frame_referenced(const uint8_t *planes, int64_t width, int64_t frames, int64_t vertices,
                                  int32_t axes, int32_t forest_order, const int64_t *order,
                                  int32_t spatial, const int64_t *parent, const int64_t *nb_ptr,
                                  const int64_t *nb_idx, int32_t temporal_order, const int64_t *key,
                                  int64_t target, double step, float *out_points, const float *ref_points) {
    return decode_frame(planes, width, frames, vertices, axes, forest_order, order, spatial, parent,
                        nb_ptr, nb_idx, temporal_order, key, target, step, out_points, NULL, ref_points);
}

int animz_decode_frame_lattice(const uint8_t *planes, int64_t width, int64_t frames, int64_t vertices,
                               int32_t axes, int32_t forest_order, const int64_t *order,
                               int32_t spatial, const int64_t *parent, const int64_t *nb_ptr,
                               const int64_t *nb_idx, int32_t temporal_order, const int64_t *key,
                               int64_t target, int64_t *out_lattice) {
    return decode_frame(planes, width, frames, vertices, axes, forest_order, order, spatial, parent,
                        nb_ptr, nb_idx, temporal_order, key, target, 0.0, NULL, out_lattice, NULL);
}

/* An affine-predicted chunk (stages/affine_predict.py), frames 0..upto: frame t from the decoded
 * frame t-1 as x + ((A (x - c) + (b << (a_bits - b_bits)) + half) >> a_bits) + residual, with c
 * the floor of its segment's mean in frame t-1. Every frame depends on the previous one through
 * the centroids, so a single frame (last_only) rebuilds those before it. Output into out_rows
 * (points) or out_lattice, one of them non-NULL (last_only: frame upto alone, in row 0).
 * Returns 0, or -1 when memory runs out. */
static int decode_affine(const uint8_t *planes, int64_t width, int64_t frames, int64_t vertices,
                         int32_t axes, int32_t forest_order, const int64_t *order,
                         int32_t spatial, const int64_t *parent, const int64_t *nb_ptr,
                         const int64_t *nb_idx, const int64_t *key, const int32_t *labels,
                         int64_t segments, const int64_t *params, int32_t a_bits, int32_t b_bits,
                         int64_t upto, int32_t last_only, double step, float *const *out_rows,
                         int64_t *out_lattice) {
    int64_t n = vertices * 3;
    int64_t group = AFFINE_GROUP < upto ? AFFINE_GROUP : (upto > 0 ? upto : 1);
    int64_t *x = malloc(sizeof(int64_t) * (size_t)(n > 0 ? group * n : 1));
    int64_t *pos = malloc(sizeof(int64_t) * (size_t)(n > 0 ? n : 1));
    int64_t *cen = malloc(sizeof(int64_t) * (size_t)(3 * segments + 1));
    int64_t *sums = calloc((size_t)(3 * segments + 1), sizeof(int64_t));  /* of the frame in pos */
    int64_t *members = calloc((size_t)(segments + 1), sizeof(int64_t));
    int64_t total[3 * AFFINE_GROUP];
    if (!x || !pos || !cen || !sums || !members) {
        free(x); free(pos); free(cen); free(sums); free(members);
        return ANIMZ_E_NOMEM;
    }
    int64_t shift = a_bits - b_bits, half = a_bits ? INT64_C(1) << (a_bits - 1) : 0;
    memcpy(pos, key, sizeof(int64_t) * (size_t)n);
    for (int64_t v = 0; v < vertices; v++) {  /* sums wrap modulo 2^64 as numpy's */
        members[labels[v]]++;
        for (int a = 0; a < 3; a++) sums[3 * labels[v] + a] += pos[3 * v + a];
    }
    if (!last_only || upto == 0) {
        if (out_rows) for (int64_t j = 0; j < n; j++) out_rows[0][j] = (float)((double)pos[j] * step);
        else memcpy(out_lattice, pos, sizeof(int64_t) * (size_t)n);
    }
    for (int64_t f0 = 0; f0 < upto; f0 += group) {
        int64_t g_count = f0 + group < upto ? group : upto - f0, m = 3 * g_count;
        planes_to_group(planes, width, frames, vertices, axes, forest_order, order, f0, g_count, x);
        if (spatial != SPATIAL_NONE)
            undo_spatial_group(x, m, vertices, spatial, order, parent, nb_ptr, nb_idx, total);
        for (int64_t g = 0; g < g_count; g++) {
            int64_t f = f0 + g + 1;  /* output frame */
            int write = !last_only || f == upto;
            float *row = out_rows ? out_rows[last_only ? 0 : f] : NULL;
            int64_t *lat = out_lattice ? out_lattice + (last_only ? 0 : f * n) : NULL;
            const int64_t *frame_params = params + (f - 1) * segments * 12;
            for (int64_t s = 0; s < segments; s++)
                for (int a = 0; a < 3; a++) cen[3 * s + a] = floor_div(sums[3 * s + a], members[s] ? members[s] : 1);
            memset(sums, 0, sizeof(int64_t) * (size_t)(3 * segments));  /* now of frame f, as it is made */
            for (int64_t v = 0; v < vertices; v++) {
                int64_t s = labels[v], *p = pos + 3 * v;
                const int64_t *c = cen + 3 * s, *q = frame_params + 12 * s, *r = x + v * m + 3 * g;
                int64_t d0 = p[0] - c[0], d1 = p[1] - c[1], d2 = p[2] - c[2], next[3];
                for (int a = 0; a < 3; a++) {
                    const int64_t *row_a = q + 4 * a;
                    int64_t motion = row_a[0] * d0 + row_a[1] * d1 + row_a[2] * d2 +
                                     (int64_t)((uint64_t)row_a[3] << shift);
                    next[a] = p[a] + ((motion + half) >> a_bits) + r[a];
                }
                for (int a = 0; a < 3; a++) {
                    p[a] = next[a];
                    sums[3 * s + a] += next[a];
                    if (write) {
                        if (row) row[3 * v + a] = (float)((double)next[a] * step);
                        else lat[3 * v + a] = next[a];
                    }
                }
            }
        }
    }
    free(x); free(pos); free(cen); free(sums); free(members);
    return 0;
}

int animz_decode_affine_points(const uint8_t *planes, int64_t width, int64_t frames, int64_t vertices,
                               int32_t axes, int32_t forest_order, const int64_t *order,
                               int32_t spatial, const int64_t *parent, const int64_t *nb_ptr,
                               const int64_t *nb_idx, const int64_t *key, const int32_t *labels,
                               int64_t segments, const int64_t *params, int32_t a_bits, int32_t b_bits,
                               int64_t upto, double step, float *const *out_rows) {
    return decode_affine(planes, width, frames, vertices, axes, forest_order, order, spatial, parent, nb_ptr,
                         nb_idx, key, labels, segments, params, a_bits, b_bits, upto, 0, step, out_rows, NULL);
}

int animz_decode_affine_lattice(const uint8_t *planes, int64_t width, int64_t frames, int64_t vertices,
                                int32_t axes, int32_t forest_order, const int64_t *order,
                                int32_t spatial, const int64_t *parent, const int64_t *nb_ptr,
                                const int64_t *nb_idx, const int64_t *key, const int32_t *labels,
                                int64_t segments, const int64_t *params, int32_t a_bits, int32_t b_bits,
                                int64_t upto, int64_t *out_lattice) {
    return decode_affine(planes, width, frames, vertices, axes, forest_order, order, spatial, parent, nb_ptr,
                         nb_idx, key, labels, segments, params, a_bits, b_bits, upto, 0, 0.0, NULL, out_lattice);
}

int animz_decode_affine_frame_points(const uint8_t *planes, int64_t width, int64_t frames, int64_t vertices,
                                     int32_t axes, int32_t forest_order, const int64_t *order,
                                     int32_t spatial, const int64_t *parent, const int64_t *nb_ptr,
                                     const int64_t *nb_idx, const int64_t *key, const int32_t *labels,
                                     int64_t segments, const int64_t *params, int32_t a_bits, int32_t b_bits,
                                     int64_t target, double step, float *out_points) {
    return decode_affine(planes, width, frames, vertices, axes, forest_order, order, spatial, parent, nb_ptr,
                         nb_idx, key, labels, segments, params, a_bits, b_bits, target, 1, step, &out_points, NULL);
}

int animz_decode_affine_frame_lattice(const uint8_t *planes, int64_t width, int64_t frames, int64_t vertices,
                                      int32_t axes, int32_t forest_order, const int64_t *order,
                                      int32_t spatial, const int64_t *parent, const int64_t *nb_ptr,
                                      const int64_t *nb_idx, const int64_t *key, const int32_t *labels,
                                      int64_t segments, const int64_t *params, int32_t a_bits, int32_t b_bits,
                                      int64_t target, int64_t *out_lattice) {
    return decode_affine(planes, width, frames, vertices, axes, forest_order, order, spatial, parent, nb_ptr,
                         nb_idx, key, labels, segments, params, a_bits, b_bits, target, 1, 0.0, NULL, out_lattice);
}

/* ---- encoding ---------------------------------------------------------------------------- */

static inline uint64_t zigzag(int64_t v) { return ((uint64_t)v << 1) ^ (uint64_t)(v >> 63); }

/* Branch-free (the zero test mispredicts on residuals, 3x slower): lzcnt counts 64 zeros in 0;
 * without it, c | 1 has c's bit length for c >= 1, and 1 for c = 0, which the comparison
 * takes back to 0. */
#if defined(__LZCNT__)
static inline int64_t bit_length(uint64_t c) { return 64 - (int64_t)_lzcnt_u64(c); }
#else
static inline int64_t bit_length(uint64_t c) { return 64 - __builtin_clzll(c | 1) - (c == 0); }
#endif

/* bit_length in the form compilers vectorise (vplzcntq), for loops over arrays of codes. */
static inline int64_t bit_length_wide(uint64_t c) { return 64 - __builtin_clzll(c | 1) - (c == 0); }

/* Lattice coordinates: rint(points / step) in float64, as UniformQuantizer.encode. */
void animz_quantize(const float *points, int64_t n, double step, int64_t *out) {
    for (int64_t j = 0; j < n; j++) out[j] = (int64_t)rint((double)points[j] / step);
}

/* Frames coded against earlier ones with nothing left to code (animz.reference, all residuals
 * zero): each referenced point on the lattice and back, float32(rint(x / step) * step), the
 * value animz_decode_inter_referenced gives them. One frame a row, each pointer of count. */
void animz_requantize(const float *const *rows, int64_t count, int64_t n, double step, float *const *out_rows) {
    for (int64_t f = 0; f < count; f++) {
        const float *x = rows[f];
        float *out = out_rows[f];
        /* + 0.0: +0.0 where rint gives -0.0 (x in (-step/2, 0]), as the general path's int64 does;
         * an exact integer otherwise, so the same value (and it vectorises, a conversion would not) */
        for (int64_t j = 0; j < n; j++) out[j] = (float)((rint((double)x[j] / step) + 0.0) * step);
    }
}

/* As animz_quantize into int32 (half the memory): the caller has checked every value fits. */
void animz_quantize32(const float *points, int64_t n, double step, int32_t *out) {
    for (int64_t j = 0; j < n; j++) out[j] = (int32_t)rint((double)points[j] / step);
}

void animz_quantize_frames32(const float *const *frames, int64_t count, int64_t n, double step, int32_t *out) {
    for (int64_t f = 0; f < count; f++) animz_quantize32(frames[f], n, step, out + f * n);
}

/* Max Euclidean error of the float32 decoding of `lattice` against `points` (`rows` x 3
 * each) and the sum of squared errors, in float64 (the max of square roots is the square
 * root of the max: sqrt is monotonic and correctly rounded). */
/* A lattice is int64, or int32 (`narrow`: what the encoder keeps when the values fit, half the
 * memory); the kernels read either, widening each value to int64 before any arithmetic, so
 * they compute the same integers from both. The branch is loop-invariant (unswitched). */
static inline int64_t lattice_at(const void *lattice, int32_t narrow, int64_t j) {
    return narrow ? (int64_t)((const int32_t *)lattice)[j] : ((const int64_t *)lattice)[j];
}

/* measure's pass over `rows` rows, continuing its running max square and sum (one sum, row
 * after row: frames measured one after another give the same float64 as one array). */
static void measure_rows(const float *points, const void *lattice, int32_t narrow, int64_t rows, double step,
                         double *max_sq, double *sum_sq) {
    double mx = *max_sq, total = *sum_sq, e2[BLOCK];
    for (int64_t v0 = 0; v0 < rows; v0 += BLOCK) {
        int64_t m = rows - v0 < BLOCK ? rows - v0 : BLOCK, l = 3 * v0;
        const float *q = points + 3 * v0;
        for (int64_t i = 0; i < m; i++) {  /* no reduction here: this loop vectorises */
            double d0 = (double)(float)((double)lattice_at(lattice, narrow, l + 3 * i) * step) - (double)q[3 * i];
            double d1 = (double)(float)((double)lattice_at(lattice, narrow, l + 3 * i + 1) * step) - (double)q[3 * i + 1];
            double d2 = (double)(float)((double)lattice_at(lattice, narrow, l + 3 * i + 2) * step) - (double)q[3 * i + 2];
            e2[i] = d0 * d0 + d1 * d1 + d2 * d2;
        }
        for (int64_t i = 0; i < m; i++) { mx = e2[i] > mx ? e2[i] : mx; total += e2[i]; }
    }
    *max_sq = mx;
    *sum_sq = total;
}

static void measure(const float *points, const void *lattice, int32_t narrow, int64_t rows, double step,
                    double *max_error, double *sum_sq) {
    double mx = 0.0, total = 0.0;
    measure_rows(points, lattice, narrow, rows, step, &mx, &total);
    *max_error = sqrt(mx);
    *sum_sq = total;
}

void animz_measure_frames32(const float *const *frames, const int32_t *lattice, int64_t count, int64_t vertices,
                            double step, double *max_error, double *sum_sq) {
    double mx = 0.0, total = 0.0;
    for (int64_t f = 0; f < count; f++)
        measure_rows(frames[f], lattice + f * 3 * vertices, 1, vertices, step, &mx, &total);
    *max_error = sqrt(mx);
    *sum_sq = total;
}

void animz_measure(const float *points, const int64_t *lattice, int64_t rows, double step,
                   double *max_error, double *sum_sq) {
    measure(points, lattice, 0, rows, step, max_error, sum_sq);
}

void animz_measure32(const float *points, const int32_t *lattice, int64_t rows, double step,
                     double *max_error, double *sum_sq) {
    measure(points, lattice, 1, rows, step, max_error, sum_sq);
}

/* Largest |x| of n floats; *finite 0 when any is NaN or infinite. On the bit patterns with
 * the sign cleared, unsigned order is float order, and inf/NaN are the patterns >= 0x7f800000. */
double animz_max_abs(const float *x, int64_t n, int32_t *finite) {
    const uint32_t *bits = (const uint32_t *)x;
    uint32_t top = 0;
    for (int64_t j = 0; j < n; j++) {
        uint32_t b = bits[j] & 0x7fffffffu;
        top = b > top ? b : top;
    }
    *finite = top < 0x7f800000u;
    float value;
    memcpy(&value, &top, sizeof value);
    return (double)value;
}

double animz_max_abs_frames(const float *const *frames, int64_t count, int64_t n, int32_t *finite) {
    double top = 0.0;
    *finite = 1;
    for (int64_t f = 0; f < count; f++) {
        int32_t ok;
        double value = animz_max_abs(frames[f], n, &ok);
        top = value > top ? value : top;
        *finite &= ok;
    }
    return top;
}

/* Vertex v's three spatial codes of a frame's temporal residual row t (V x 3) into out[0],
 * out[stride], out[2 * stride]: the one rule of each spatial mode for every encode loop.
 * Loops call it through SPATIAL_LOOP, so that each mode's loop is compiled with the mode a
 * constant (a test of it per vertex made the passes 1.3-1.5x slower). */
static inline __attribute__((always_inline)) void vertex_codes(const int64_t *t, int64_t v, int spatial, const int64_t *parent,
                                const int64_t *nb_ptr, const int64_t *nb_idx, uint64_t *out, int64_t stride) {
    const int64_t *tv = t + 3 * v;
    if (spatial == SPATIAL_NONE) {
        for (int a = 0; a < 3; a++) out[a * stride] = zigzag(tv[a]);
    } else if (spatial == SPATIAL_PARENT) {
        int64_t u = parent[v];
        for (int a = 0; a < 3; a++) out[a * stride] = zigzag(tv[a] - (u >= 0 ? t[3 * u + a] : 0));
    } else {
        int64_t lo = nb_ptr[v], hi = nb_ptr[v + 1], c = hi - lo;
        int64_t s0 = 0, s1 = 0, s2 = 0;
        for (int64_t k = lo; k < hi; k++) {
            const int64_t *q = t + 3 * nb_idx[k];
            s0 += q[0]; s1 += q[1]; s2 += q[2];
        }
        int64_t d = c > 0 ? c : 1;
        out[0] = zigzag(tv[0] - floor_div(s0 + c / 2, d));
        out[stride] = zigzag(tv[1] - floor_div(s1 + c / 2, d));
        out[2 * stride] = zigzag(tv[2] - floor_div(s2 + c / 2, d));
    }
}

/* BODY once per spatial mode, MODE the mode there as a constant. */
#define SPATIAL_LOOP(spatial, MODE, BODY)                                   \
    switch (spatial) {                                                      \
    case SPATIAL_NONE: { const int MODE = SPATIAL_NONE; BODY; } break;      \
    case SPATIAL_PARENT: { const int MODE = SPATIAL_PARENT; BODY; } break;  \
    default: { const int MODE = SPATIAL_MEAN; BODY; } break;                \
    }

/* Spatial residuals of one frame's temporal residual row t (V x 3) into codes (V x 3 zigzag). */
static void spatial_codes(const int64_t *t, int64_t vertices, int spatial, const int64_t *parent,
                          const int64_t *nb_ptr, const int64_t *nb_idx, uint64_t *codes) {
    SPATIAL_LOOP(spatial, mode,
                 for (int64_t v = 0; v < vertices; v++)
                     vertex_codes(t, v, mode, parent, nb_ptr, nb_idx, codes + 3 * v, 1))
}

#define GROUP 16  /* frames per transposition group of the trajectory-major layout */

/* spatial_codes, the running max and cost, and the frame-major layouts' plane writes, block
 * by block of a frame's temporal row `t` through an L1-sized buffer (the same codes, bytes
 * and sums as three passes through a row of codes, which outgrows L2 on large meshes).
 * `order` NULL: native vertex order; `dst` NULL: cost only. */
#define ROW_BLOCK 512
static void fused_row(const int64_t *t, int64_t vertices, int spatial, const int64_t *parent,
                      const int64_t *nb_ptr, const int64_t *nb_idx, const int64_t *order,
                      uint8_t *dst, int64_t width, int64_t count, int64_t s_a, uint64_t *top, int64_t *bits) {
    uint64_t hi = *top, c[3 * ROW_BLOCK];
    int64_t sum = *bits;
    for (int64_t p0 = 0; p0 < vertices; p0 += ROW_BLOCK) {
        int64_t m = vertices - p0 < ROW_BLOCK ? vertices - p0 : ROW_BLOCK;
        SPATIAL_LOOP(spatial, mode,  /* c[a * ROW_BLOCK + i]: axis-major, as the planes */
                     for (int64_t i = 0; i < m; i++)
                         vertex_codes(t, order ? order[p0 + i] : p0 + i, mode, parent, nb_ptr, nb_idx, c + i, ROW_BLOCK))
        for (int a = 0; a < 3; a++) {
            const uint64_t *ca = c + a * ROW_BLOCK;
            for (int64_t i = 0; i < m; i++) { hi = ca[i] > hi ? ca[i] : hi; sum += bit_length_wide(ca[i]); }
            if (dst)
                for (int64_t b = 0; b < width; b++) {
                    uint8_t *out = dst + b * count + a * s_a + p0;
                    for (int64_t i = 0; i < m; i++) out[i] = (uint8_t)(ca[i] >> (8 * b));
                }
        }
    }
    *top = hi;
    *bits = sum;
}

/* Frame f's temporal residuals, `n` values (order 0: the rows are temporal residuals already,
 * as affine hands them over; order 2 from the second frame on). */
static void temporal_row(const void *lattice, int32_t narrow, int64_t f, int64_t n, int32_t temporal_order,
                         int64_t *t) {
    int64_t next = (f + 1) * n, cur = f * n, prev = (f - 1) * n;
    if (temporal_order == 0) {
        for (int64_t j = 0; j < n; j++) t[j] = lattice_at(lattice, narrow, cur + j);
    } else if (temporal_order == 2 && f > 0) {
        for (int64_t j = 0; j < n; j++)
            t[j] = lattice_at(lattice, narrow, next + j) - 2 * lattice_at(lattice, narrow, cur + j)
                   + lattice_at(lattice, narrow, prev + j);
    } else {
        for (int64_t j = 0; j < n; j++)
            t[j] = lattice_at(lattice, narrow, next + j) - lattice_at(lattice, narrow, cur + j);
    }
}

/* encode_inter_rows for the frame-major layouts (fva, afv): each frame's temporal row, then
 * fused_row (no row of codes). */
static int encode_rows_frame_major(const void *lattice, int32_t narrow, int64_t frames, int64_t vertices,
                                   int32_t temporal_order, int spatial, const int64_t *parent,
                                   const int64_t *nb_ptr, const int64_t *nb_idx, const int64_t *order,
                                   int64_t width, uint8_t *planes, int64_t s_f, int64_t s_a,
                                   uint64_t *max_code, int64_t *cost) {
    int64_t n = vertices * 3, count = frames * n, bits = 0;
    uint64_t top = 0;
    int64_t *t = malloc(sizeof(int64_t) * (size_t)(n > 0 ? n : 1));
    if (!t) return ANIMZ_E_NOMEM;
    for (int64_t f = 0; f < frames; f++) {
        temporal_row(lattice, narrow, f, n, temporal_order, t);
        fused_row(t, vertices, spatial, parent, nb_ptr, nb_idx, order, planes ? planes + f * s_f : NULL, width,
                  count, s_a, &top, &bits);
    }
    free(t);
    *max_code = top;
    *cost = bits;
    return 0;
}

/* The inter stream of a chunk of `frames`+1 lattice frames (temporal_order 0: of `frames`
 * rows of temporal residuals), frame by frame: temporal row, spatial codes, then the low `width`
 * bytes of every code into the planes (the trajectory-major layout through a group buffer,
 * so that its writes are runs of GROUP bytes). Returns the largest code and the cost; when
 * the largest code needs more than `width` bytes the planes are incomplete and the caller
 * runs again wider. With `planes` NULL only the largest code and the cost (sum of code bit
 * lengths, the plan search's estimate). Returns -1 when memory runs out. */
static int encode_inter_rows(const void *lattice, int32_t narrow, int64_t frames, int64_t vertices,
                             int32_t temporal_order, int32_t spatial, const int64_t *order,
                             const int64_t *parent, const int64_t *nb_ptr, const int64_t *nb_idx,
                             int32_t axes, int32_t forest_order, int64_t width, uint8_t *planes,
                             uint64_t *max_code, int64_t *cost) {
    int64_t n = vertices * 3, count = frames * n, s_f, s_v, s_a, bits = 0;
    uint64_t top = 0;
    layout_strides(axes, frames, vertices, &s_f, &s_v, &s_a);
    if (axes != AXES_AVF)
        return encode_rows_frame_major(lattice, narrow, frames, vertices, temporal_order, spatial, parent, nb_ptr,
                                       nb_idx, forest_order ? order : NULL, width, planes, s_f, s_a, max_code, cost);
    int64_t group = GROUP;
    int64_t *t = malloc(sizeof(int64_t) * (size_t)(n > 0 ? n : 1));
    uint64_t *codes = malloc(sizeof(uint64_t) * (size_t)(n > 0 ? n * group : 1));
    if (!t || !codes) { free(t); free(codes); return ANIMZ_E_NOMEM; }
    for (int64_t f0 = 0; f0 < frames; f0 += group) {
        int64_t g_end = f0 + group < frames ? f0 + group : frames;
        for (int64_t f = f0; f < g_end; f++) {
            temporal_row(lattice, narrow, f, n, temporal_order, t);
            uint64_t *row = codes + (f - f0) * n;
            spatial_codes(t, vertices, spatial, parent, nb_ptr, nb_idx, row);
            for (int64_t j = 0; j < n; j++) { top = row[j] > top ? row[j] : top; bits += bit_length_wide(row[j]); }
        }
        if (planes)
            for (int64_t a = 0; a < 3; a++)
                for (int64_t p = 0; p < vertices; p++) {
                    int64_t v = forest_order ? order[p] : p;
                    for (int64_t b = 0; b < width; b++) {
                        uint8_t *dst = planes + b * count + a * s_a + p * s_v;
                        for (int64_t f = f0; f < g_end; f++)
                            dst[f] = (uint8_t)(codes[(f - f0) * n + 3 * v + a] >> (8 * b));
                    }
                }
    }
    free(t); free(codes);
    *max_code = top;
    *cost = bits;
    return 0;
}

int animz_encode_inter_planes(const int64_t *lattice, int64_t frames, int64_t vertices,
                              int32_t temporal_order, int32_t spatial, const int64_t *order,
                              const int64_t *parent, const int64_t *nb_ptr, const int64_t *nb_idx,
                              int32_t axes, int32_t forest_order, int64_t width, uint8_t *planes,
                              uint64_t *max_code, int64_t *cost) {
    return encode_inter_rows(lattice, 0, frames, vertices, temporal_order, spatial, order, parent, nb_ptr,
                             nb_idx, axes, forest_order, width, planes, max_code, cost);
}

int animz_encode_inter_planes32(const int32_t *lattice, int64_t frames, int64_t vertices,
                                int32_t temporal_order, int32_t spatial, const int64_t *order,
                                const int64_t *parent, const int64_t *nb_ptr, const int64_t *nb_idx,
                                int32_t axes, int32_t forest_order, int64_t width, uint8_t *planes,
                                uint64_t *max_code, int64_t *cost) {
    return encode_inter_rows(lattice, 1, frames, vertices, temporal_order, spatial, order, parent, nb_ptr,
                             nb_idx, axes, forest_order, width, planes, max_code, cost);
}

int animz_inter_cost(const int64_t *lattice, int64_t frames, int64_t vertices, int32_t temporal_order,
                     int32_t spatial, const int64_t *order, const int64_t *parent, const int64_t *nb_ptr,
                     const int64_t *nb_idx, uint64_t *max_code, int64_t *cost) {
    return encode_inter_rows(lattice, 0, frames, vertices, temporal_order, spatial, order, parent, nb_ptr,
                             nb_idx, AXES_FVA, 0, 0, NULL, max_code, cost);
}

int animz_inter_cost32(const int32_t *lattice, int64_t frames, int64_t vertices, int32_t temporal_order,
                       int32_t spatial, const int64_t *order, const int64_t *parent, const int64_t *nb_ptr,
                       const int64_t *nb_idx, uint64_t *max_code, int64_t *cost) {
    return encode_inter_rows(lattice, 1, frames, vertices, temporal_order, spatial, order, parent, nb_ptr,
                             nb_idx, AXES_FVA, 0, 0, NULL, max_code, cost);
}

/* Keyframe decision costs of a frame `now` after `prev` (float32, V x 3), both put on the
 * lattice as rint(x * inverse_step) on the fly (a multiply, not the exact quantiser's divide:
 * an estimate needs no more, and numpy computes the same): the inter cost (delta, then parent
 * spatial prediction) and the intra cost (TreeDeltaIntra), over every `stride`-th vertex
 * (and all roots): a cut shows on any sample. */
void animz_cut_costs(const float *now, const float *prev, int64_t vertices, int64_t stride,
                     double inverse_step, const int64_t *parent, const int64_t *roots,
                     int64_t root_count, int64_t *inter_cost, int64_t *intra_cost) {
    int64_t inter = 0, intra = 0;
    int64_t *q = stride == 1 ? malloc(sizeof(int64_t) * (size_t)(6 * vertices + 1)) : NULL;
    if (q) {  /* every vertex: each value put on the lattice once, then block by block the
               * residuals against the parents gathered and their bit lengths summed (vectorised
               * passes); the same integers as the loop below */
        int64_t *t = q + 3 * vertices, r_inter[3 * BLOCK], r_intra[3 * BLOCK];
        for (int64_t j = 0; j < 3 * vertices; j++) {
            q[j] = (int64_t)rint((double)now[j] * inverse_step);
            t[j] = q[j] - (int64_t)rint((double)prev[j] * inverse_step);
        }
        for (int64_t v0 = 0; v0 < vertices; v0 += BLOCK) {
            int64_t n = vertices - v0 < BLOCK ? vertices - v0 : BLOCK;
            for (int64_t i = 0; i < n; i++) {
                int64_t v = v0 + i, u = parent[v];
                for (int a = 0; a < 3; a++) {
                    r_inter[3 * i + a] = u >= 0 ? t[3 * v + a] - t[3 * u + a] : t[3 * v + a];
                    r_intra[3 * i + a] = u >= 0 ? q[3 * v + a] - q[3 * u + a] : 0;  /* roots: below */
                }
            }
            for (int64_t j = 0; j < 3 * n; j++) {
                inter += bit_length_wide(zigzag(r_inter[j]));
                intra += bit_length_wide(zigzag(r_intra[j]));
            }
        }
        free(q);
        vertices = 0;  /* the sampled loop below has nothing left to do */
    }
    /* sampled (or no memory): no buffers, a parent's lattice values are recomputed (it is near
     * in memory), which moves a third of the bytes a buffered pass would */
    for (int64_t v = 0; v < vertices; v += stride) {
        int64_t u = parent[v];
        for (int a = 0; a < 3; a++) {
            int64_t qv = (int64_t)rint((double)now[3 * v + a] * inverse_step);
            int64_t tv = qv - (int64_t)rint((double)prev[3 * v + a] * inverse_step);
            if (u >= 0) {
                int64_t qu = (int64_t)rint((double)now[3 * u + a] * inverse_step);
                int64_t tu = qu - (int64_t)rint((double)prev[3 * u + a] * inverse_step);
                inter += bit_length(zigzag(tv - tu));
                intra += bit_length(zigzag(qv - qu));
            } else {
                inter += bit_length(zigzag(tv));
            }
        }
    }
    for (int64_t k = 0; k < root_count; k++)
        for (int a = 0; a < 3; a++) {
            int64_t q = (int64_t)rint((double)now[3 * roots[k] + a] * inverse_step);
            int64_t before = k ? (int64_t)rint((double)now[3 * roots[k - 1] + a] * inverse_step) : 0;
            intra += bit_length(zigzag(q - before));
        }
    *inter_cost = inter;
    *intra_cost = intra;
}

/* ---- topology ------------------------------------------------------------------------------ */

/* The polygon edge graph as CSR with distinct neighbours (edge_graph's scipy matrix, each
 * row in the order its neighbours are first listed rather than sorted): every face edge,
 * closing back to the face's first vertex, both ways, self loops dropped. `indices` needs room for 2 * (number of face vertices). Returns the number
 * of stored neighbours, or -1 when memory runs out. Inputs are checked by the caller. */
int64_t animz_edge_csr(const int64_t *face_counts, int64_t faces, const int64_t *face_indices,
                       int64_t vertices, int64_t *indptr, int64_t *indices) {
    int64_t *fill = calloc((size_t)(vertices + 1), sizeof(int64_t));
    if (!fill) return ANIMZ_E_NOMEM;
    memset(indptr, 0, sizeof(int64_t) * (size_t)(vertices + 1));
    for (int pass = 0; pass < 2; pass++) {
        int64_t start = 0;
        for (int64_t f = 0; f < faces; f++) {
            int64_t c = face_counts[f];
            for (int64_t k = 0; k < c; k++) {
                int64_t a = face_indices[start + k], b = face_indices[start + (k + 1 == c ? 0 : k + 1)];
                if (a == b) continue;
                if (pass == 0) { indptr[a + 1]++; indptr[b + 1]++; }
                else { indices[fill[a]++] = b; indices[fill[b]++] = a; }
            }
            start += c;
        }
        if (pass == 0) {
            for (int64_t v = 0; v < vertices; v++) indptr[v + 1] += indptr[v];
            for (int64_t v = 0; v < vertices; v++) fill[v] = indptr[v];
        }
    }
    /* drop repeats (an edge of two faces is listed twice; `fill` now marks the row that last
     * kept a neighbour, as row + 1) and compact; rows keep their first-listed order (the
     * forest and the neighbour sums do not depend on it) */
    int64_t out = 0;
    memset(fill, 0, sizeof(int64_t) * (size_t)(vertices + 1));
    for (int64_t v = 0; v < vertices; v++) {
        int64_t lo = indptr[v], hi = indptr[v + 1];
        indptr[v] = out;
        for (int64_t i = lo; i < hi; i++) {  /* branch-free: repeats are half the entries */
            int64_t w = indices[i];
            indices[out] = w;
            out += fill[w] != v + 1;
            fill[w] = v + 1;
        }
    }
    indptr[vertices] = out;
    free(fill);
    return out;
}

/* spanning_forest's breadth-first forest: roots are the lowest vertex of every component, all
 * grown together level by level; a vertex's parent is its lowest neighbour on the level
 * above; each level in ascending order. Computed as: the depth of every vertex (its distance
 * from its component's lowest vertex, whatever order a search visits it in) and, in the same
 * search, each parent as the lowest neighbour one level up; then the order as a counting sort
 * by depth of the vertices in ascending order (each level comes out ascending). Fills
 * parent (V), order (V, level after level) and level_ends (end offset of each level in
 * order); returns the number of levels, -1 when memory runs out. */
int64_t animz_spanning_forest(const int64_t *indptr, const int64_t *indices, int64_t vertices,
                              int64_t *parent, int64_t *order, int64_t *level_ends) {
    int64_t *depth = malloc(sizeof(int64_t) * (size_t)(vertices > 0 ? vertices : 1));
    int64_t *at = malloc(sizeof(int64_t) * (size_t)(vertices + 1));
    if (!depth || !at) { free(depth); free(at); return ANIMZ_E_NOMEM; }
    int64_t deepest = -1;
    for (int64_t v = 0; v < vertices; v++) depth[v] = -1;
    for (int64_t r = 0; r < vertices; r++) {  /* components, lowest vertex first; order is the queue */
        if (depth[r] >= 0) continue;
        int64_t head = 0, tail = 0;
        depth[r] = 0;
        order[tail++] = r;
        parent[r] = -1;
        while (head < tail) {
            int64_t u = order[head++], d = depth[u] + 1;
            for (int64_t k = indptr[u]; k < indptr[u + 1]; k++) {
                int64_t w = indices[k];
                if (depth[w] < 0) { depth[w] = d; parent[w] = u; order[tail++] = w; }
                else if (depth[w] == d && u < parent[w]) parent[w] = u;  /* every u one level up sees w */
            }
        }
        if (depth[order[tail - 1]] > deepest) deepest = depth[order[tail - 1]];
    }
    int64_t levels = deepest + 1;
    for (int64_t d = 0; d <= levels; d++) at[d] = 0;
    for (int64_t v = 0; v < vertices; v++) at[depth[v] + 1]++;
    for (int64_t d = 0; d < levels; d++) { at[d + 1] += at[d]; level_ends[d] = at[d + 1]; }
    for (int64_t v = 0; v < vertices; v++) order[at[depth[v]]++] = v;
    free(depth); free(at);
    return levels;
}

/* The neighbours of each vertex on shallower levels (depth[w] < depth[v]), as CSR: rows of
 * the edge graph's CSR filtered, in their order. `out_ptr` (V + 1), `out_idx` (room for
 * indptr[V]). Returns the number kept. */
int64_t animz_earlier_neighbours(const int64_t *indptr, const int64_t *indices, int64_t vertices,
                                 const int64_t *depth, int64_t *out_ptr, int64_t *out_idx) {
    int64_t out = 0;
    for (int64_t v = 0; v < vertices; v++) {
        out_ptr[v] = out;
        for (int64_t k = indptr[v]; k < indptr[v + 1]; k++)
            if (depth[indices[k]] < depth[v]) out_idx[out++] = indices[k];
    }
    out_ptr[vertices] = out;
    return out;
}

/* The integers of a zstd-planes payload (width x count planes): codes assembled plane by
 * plane, then unzigzagged (ZstdResidualCodec.decode). */
void animz_unzigzag_planes(const uint8_t *planes, int64_t width, int64_t count, int64_t *out) {
    uint64_t *codes = (uint64_t *)out;
    for (int64_t i = 0; i < count; i++) codes[i] = planes[i];
    for (int64_t b = 1; b < width; b++) {
        const uint8_t *plane = planes + b * count;
        for (int64_t i = 0; i < count; i++) codes[i] |= (uint64_t)plane[i] << (8 * b);
    }
    for (int64_t i = 0; i < count; i++) out[i] = unzigzag(codes[i]);
}

/* The 8 x 8 bit matrix of a word, transposed: bit i of byte k <-> bit k of byte i (Hacker's
 * Delight 7-3). Its own inverse, so one rule serves both directions of the bit planes. */
static uint64_t transpose8(uint64_t x) {
    uint64_t t;
    t = (x ^ (x >> 7)) & 0x00AA00AA00AA00AAULL; x ^= t ^ (t << 7);
    t = (x ^ (x >> 14)) & 0x0000CCCC0000CCCCULL; x ^= t ^ (t << 14);
    t = (x ^ (x >> 28)) & 0x00000000F0F0F0F0ULL; x ^= t ^ (t << 28);
    return x;
}

static uint64_t load8(const uint8_t *p, int64_t n) {
    uint64_t x = 0;
    for (int64_t i = 0; i < n; i++) x |= (uint64_t)p[i] << (8 * i);
    return x;
}

void animz_bits_from_bytes(const uint8_t *bytes, int64_t count, uint8_t *bits) {
    int64_t stride = (count + 7) / 8, full = count / 8, j = 0;
#if defined(__AVX2__)
    /* 32 bytes at a time: the byte sign bits (movemask) are bit 7 of bytes 8j .. 8j + 31 in
     * the order the planes want, 4 output bytes; doubling every byte brings up the next bit */
    for (; j + 4 <= full; j += 4) {
        __m256i x = _mm256_loadu_si256((const __m256i *)(bytes + 8 * j));
        for (int k = 7; k >= 0; k--) {
            uint32_t m = (uint32_t)_mm256_movemask_epi8(x);
            memcpy(bits + k * stride + j, &m, 4);  /* little-endian, as the header requires */
            x = _mm256_add_epi8(x, x);
        }
    }
#endif
    for (; j < stride; j++) {
        uint64_t x;
        if (j < full)
            memcpy(&x, bytes + 8 * j, 8);  /* one load (little-endian, as load8), not eight */
        else
            x = load8(bytes + 8 * j, count - 8 * j);
        uint64_t y = transpose8(x);
        for (int k = 0; k < 8; k++) bits[k * stride + j] = (uint8_t)(y >> (8 * k));
    }
}

static void store8(uint8_t *p, uint64_t x, int64_t n) {
    for (int64_t i = 0; i < n; i++) p[i] = (uint8_t)(x >> (8 * i));  /* byte i = bits 8i.., any host order */
}

/* Byte j of each of the 8 bit planes (`stride` bytes apart) as one word, plane k in byte k. */
static inline uint64_t column8(const uint8_t *bits, int64_t stride, int64_t j) {
    uint64_t x = 0;
    for (int k = 0; k < 8; k++) x |= (uint64_t)bits[k * stride + j] << (8 * k);
    return x;
}

int64_t animz_bytes_from_bits(const uint8_t *bits, int64_t count, uint8_t *bytes) {
    int64_t stride = (count + 7) / 8, full = count / 8, j = 0;
#if defined(__AVX2__)
    /* 32 bytes at a time (codes 8j .. 8j + 31): byte m of plane k spread over codes 8m .. 8m + 7,
     * each code's bit k set where its bit of that byte is (bits_from_bytes undone) */
    const __m256i spread = _mm256_setr_epi8(0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 1,
                                            2, 2, 2, 2, 2, 2, 2, 2, 3, 3, 3, 3, 3, 3, 3, 3);
    const __m256i bit_of_code = _mm256_set1_epi64x((long long)0x8040201008040201ULL);
    for (; j + 4 <= full; j += 4) {
        __m256i out = _mm256_setzero_si256();
        for (int k = 0; k < 8; k++) {
            uint32_t w;
            memcpy(&w, bits + k * stride + j, 4);
            __m256i x = _mm256_and_si256(_mm256_shuffle_epi8(_mm256_set1_epi32((int)w), spread), bit_of_code);
            __m256i on = _mm256_cmpeq_epi8(x, bit_of_code);
            out = _mm256_or_si256(out, _mm256_and_si256(on, _mm256_set1_epi8((char)(1 << k))));
        }
        _mm256_storeu_si256((__m256i *)(bytes + 8 * j), out);
    }
#endif
    for (; j < full; j++) store8(bytes + 8 * j, transpose8(column8(bits, stride, j)), 8);
    if (full == stride) return ANIMZ_OK;
    uint64_t x = transpose8(column8(bits, stride, full));
    int64_t n = count - 8 * full;
    store8(bytes + 8 * full, x, n);
    return (x >> (8 * n)) ? ANIMZ_E_INVALID : ANIMZ_OK;  /* padding bits must be zero */
}

/* A stored spanning forest (topology record key `forest`, format 1.2) from its stream's
 * integers: `levels` level sizes, then `vertices` deltas of the order, then `vertices` deltas
 * of each vertex's parent's position in the order (-1 for roots). Checked as it is rebuilt:
 * the order a permutation, every parent on the level before its vertex's. Returns ANIMZ_OK,
 * ANIMZ_E_INVALID, or ANIMZ_E_NOMEM. */
int animz_forest_from_stream(const int64_t *values, int64_t levels, int64_t vertices, int64_t *order,
                             int64_t *parent, int64_t *level_ends) {
    uint8_t *seen = calloc((size_t)(vertices > 0 ? vertices : 1), 1);
    if (!seen) return ANIMZ_E_NOMEM;
    int64_t end = 0, v = 0, at = 0, rc = ANIMZ_OK;
    for (int64_t k = 0; k < levels && rc == ANIMZ_OK; k++) {
        int64_t size = values[k];
        if (size < 1 || size > vertices - end) rc = ANIMZ_E_INVALID;
        else level_ends[k] = end += size;
    }
    if (rc == ANIMZ_OK && end != vertices) rc = ANIMZ_E_INVALID;
    for (int64_t i = 0; i < vertices && rc == ANIMZ_OK; i++) {
        v += values[levels + i];
        if (v < 0 || v >= vertices || seen[v]) rc = ANIMZ_E_INVALID;
        else { seen[v] = 1; order[i] = v; }
    }
    int64_t k = 0, lo = -1, hi = 0;  /* the allowed parent positions of level k: [lo, hi) */
    for (int64_t i = 0; i < vertices && rc == ANIMZ_OK; i++) {
        if (i == level_ends[k]) { lo = k ? level_ends[k - 1] : 0; hi = level_ends[k]; k++; }
        at += values[levels + vertices + i];
        if (k == 0 ? at != -1 : (at < lo || at >= hi)) rc = ANIMZ_E_INVALID;
        else parent[order[i]] = at < 0 ? -1 : order[at];
    }
    free(seen);
    return (int)rc;
}

/* Bumped whenever a kernel's signature or meaning changes; the loader refuses a stale build. */
int animz_native_version(void) { return 21; }

/* The hash of `bytes` bytes chained onto `h`: 8-byte words by multiply-xorshift, the bytes
 * after them by FNV-1a (rows, and a trajectory frame after frame). */
static uint64_t chain_hash(uint64_t h, const uint8_t *data, int64_t bytes) {
    uint64_t w;
    int64_t b = 0;
    for (; b + 8 <= bytes; b += 8) {
        memcpy(&w, data + b, 8);
        h = (h ^ w) * 0x9E3779B97F4A7C15ULL;
        h ^= h >> 29;
    }
    for (; b < bytes; b++) h = (h ^ data[b]) * 1099511628211ULL;
    return h;
}

/* Item i's bytes: `frames` pieces of `piece` bytes, `stride` apart, from base + offsets[i]. */
typedef struct { const uint8_t *base; const int64_t *offsets; int64_t frames, piece, stride; } items_t;

static int same_items(const items_t *it, int64_t a, int64_t b) {
    const uint8_t *x = it->base + it->offsets[a], *y = it->base + it->offsets[b];
    for (int64_t f = 0; f < it->frames; f++)
        if (memcmp(x + f * it->stride, y + f * it->stride, (size_t)it->piece) != 0) return 0;
    return 1;
}

/* first[i] = the first item equal to item i, through an open-addressing table of at least
 * 2 x count slots (linear probing; a slot holds item + 1); returns the repeats or NOMEM. */
static int64_t first_equal_items(const items_t *it, int64_t count, int64_t *first) {
    int64_t size = 16;
    while (size < 2 * count) size <<= 1;
    int64_t *slots = calloc((size_t)size, sizeof(int64_t));
    uint64_t *hashes = malloc(sizeof(uint64_t) * (size_t)(count > 0 ? count : 1));
    if (!slots || !hashes) { free(slots); free(hashes); return ANIMZ_E_NOMEM; }
    for (int64_t i = 0; i < count; i++) hashes[i] = 1469598103934665603ULL;
    for (int64_t f = 0; f < it->frames; f++)  /* frame by frame: a lattice is read in its order */
        for (int64_t i = 0; i < count; i++)
            hashes[i] = chain_hash(hashes[i], it->base + it->offsets[i] + f * it->stride, it->piece);
    int64_t repeats = 0;
    for (int64_t i = 0; i < count; i++) {
        for (int64_t s = (int64_t)(hashes[i] & (uint64_t)(size - 1));; s = (s + 1) & (size - 1)) {
            int64_t held = slots[s];
            if (held == 0) { slots[s] = i + 1; first[i] = i; break; }
            if (same_items(it, held - 1, i)) { first[i] = held - 1; repeats++; break; }
        }
    }
    free(slots);
    free(hashes);
    return repeats;
}

int64_t animz_first_equal_rows(const uint8_t *rows, int64_t count, int64_t row_bytes, int64_t *first) {
    int64_t *offsets = malloc(sizeof(int64_t) * (size_t)(count > 0 ? count : 1));
    if (!offsets) return ANIMZ_E_NOMEM;
    for (int64_t i = 0; i < count; i++) offsets[i] = i * row_bytes;
    items_t it = {rows, offsets, 1, row_bytes, 0};
    int64_t out = first_equal_items(&it, count, first);
    free(offsets);
    return out;
}

int64_t animz_first_equal_columns(const uint8_t *lattice, int64_t frames, int64_t vertices, int64_t row_bytes,
                                  const int64_t *candidates, int64_t count, int64_t *first) {
    int64_t *offsets = malloc(sizeof(int64_t) * (size_t)(count > 0 ? count : 1));
    if (!offsets) return ANIMZ_E_NOMEM;
    for (int64_t i = 0; i < count; i++) offsets[i] = candidates[i] * row_bytes;
    items_t it = {lattice, offsets, frames, row_bytes, vertices * row_bytes};
    int64_t out = first_equal_items(&it, count, first);
    free(offsets);
    return out;
}

/* Bound-keeping lattice choice (pipeline/rdo.py is the reference; native.h states it). */
static inline double decoded(int64_t k, double step) { return (double)(float)((double)k * step); }

/* s[c]: the squared error of corner c for point x (per axis the nearest value's decoding, or
 * its neighbour's on the side `up` gives), summed x, y, then z. */
static inline void point_corner_errors(const float *x, const double *dec_n, const double *dec_up,
                                       const double *dec_down, unsigned up, double *s) {
    double dn[3], dd[3];
    for (int a = 0; a < 3; a++) {
        double xn = dec_n[a] - (double)x[a];
        double xo = (up >> a & 1 ? dec_up[a] : dec_down[a]) - (double)x[a];
        dn[a] = xn * xn;
        dd[a] = xo * xo;
    }
    for (int c = 0; c < 8; c++) {
        double sum = (c & 1 ? dd[0] : dn[0]) + (c & 2 ? dd[1] : dn[1]);
        s[c] = sum + (c & 4 ? dd[2] : dn[2]);
    }
}

/* worst[c] / total[c]: the largest / summed squared error of corner c over the row's points;
 * up: bit a set when axis a's neighbour is n + 1 (the first point at or above n's decoding). */
static void corner_errors(const float *const *frames, int64_t t, int64_t row, const int64_t *member_ptr,
                          const int64_t *members, double step, const int64_t *n, unsigned *up, double *worst,
                          double *total) {
    double dec_n[3], dec_up[3], dec_down[3];
    for (int a = 0; a < 3; a++) {
        dec_n[a] = decoded(n[a], step);
        dec_up[a] = decoded(n[a] + 1, step);
        dec_down[a] = decoded(n[a] - 1, step);
    }
    const float *first = frames[t] + 3 * members[member_ptr[row]];
    *up = 0;
    for (int a = 0; a < 3; a++) *up |= (unsigned)((double)first[a] >= dec_n[a]) << a;
    if (member_ptr[row + 1] - member_ptr[row] == 1) {  /* one point (no weld): its own errors, no loop */
        point_corner_errors(first, dec_n, dec_up, dec_down, *up, worst);
        for (int c = 0; c < 8; c++) total[c] = worst[c];
        return;
    }
    for (int c = 0; c < 8; c++) worst[c] = total[c] = 0.0;
    for (int64_t m = member_ptr[row]; m < member_ptr[row + 1]; m++) {
        double s[8];
        point_corner_errors(frames[t] + 3 * members[m], dec_n, dec_up, dec_down, *up, s);
        for (int c = 0; c < 8; c++) {
            worst[c] = s[c] > worst[c] ? s[c] : worst[c];
            total[c] += s[c];
        }
    }
}

/* The spatial prediction added to pred[0..width) for row v, from the temporal residuals `res`
 * (rows x width) of the rows chosen before it: 1 parent, 2 the rounded mean of its shallower
 * neighbours (pipeline/rdo.py, stages/spatial.py), 0 none. */
static void add_spatial(int64_t *pred, int64_t width, int64_t v, const int64_t *res, int32_t spatial,
                        const int64_t *parent, const int64_t *nb_ptr, const int64_t *nb_idx) {
    if (spatial == 1 && parent[v] >= 0) {
        for (int64_t a = 0; a < width; a++) pred[a] += res[parent[v] * width + a];
    } else if (spatial == 2 && nb_ptr[v + 1] > nb_ptr[v]) {
        int64_t c = nb_ptr[v + 1] - nb_ptr[v];
        for (int64_t a = 0; a < width; a++) {
            int64_t sum = 0;
            for (int64_t j = nb_ptr[v]; j < nb_ptr[v + 1]; j++) sum += res[nb_idx[j] * width + a];
            pred[a] += floor_div(sum + c / 2, c);
        }
    }
}

int animz_choose_lattice(const float *const *frames, int64_t count, int64_t rows, double step, double limit_sq,
                         const int64_t *member_ptr, const int64_t *members, const int64_t *order, int32_t spatial,
                         const int64_t *parent, const int64_t *nb_ptr, const int64_t *nb_idx,
                         int32_t temporal_order, const void *lattice, int32_t narrow, uint8_t *codes,
                         double *stats) {
    int64_t n3 = 3 * rows;
    /* the chosen frames t-2, t-1 and t (a ring), and frame t's temporal residuals */
    int64_t *ring = malloc(sizeof(int64_t) * (size_t)(4 * (n3 > 0 ? n3 : 1)));
    if (!ring) return ANIMZ_E_NOMEM;
    int64_t *res = ring + 3 * n3;
    double max_sq = 0.0, sum_sq = 0.0;
    for (int64_t j = 0; j < n3; j++) ring[j] = lattice_at(lattice, narrow, j);
    for (int64_t v = 0; v < rows; v++) codes[v] = 13;
    for (int64_t t = 1; t < count; t++) {
        int64_t *now = ring + (t % 3) * n3, *prev = ring + ((t - 1) % 3) * n3, *back = ring + ((t + 1) % 3) * n3;
        for (int64_t k = 0; k < rows; k++) {
            int64_t v = order[k], pred[3], tp[3], n[3];
            for (int a = 0; a < 3; a++) {
                int64_t p1 = prev[3 * v + a];
                tp[a] = temporal_order == 2 && t >= 2 ? 2 * p1 - back[3 * v + a] : p1;
                pred[a] = tp[a];
                n[a] = lattice_at(lattice, narrow, t * n3 + 3 * v + a);
            }
            add_spatial(pred, 3, v, res, spatial, parent, nb_ptr, nb_idx);
            double worst[8], total[8];
            unsigned up;
            corner_errors(frames, t, v, member_ptr, members, step, n, &up, worst, total);
            int64_t side[3], dn[3], dd[3];  /* per axis: the neighbour's offset, |n - pred|, |neighbour - pred| */
            for (int a = 0; a < 3; a++) {
                side[a] = up >> a & 1 ? 1 : -1;
                dn[a] = n[a] - pred[a] < 0 ? pred[a] - n[a] : n[a] - pred[a];
                int64_t o = n[a] + side[a] - pred[a];
                dd[a] = o < 0 ? -o : o;
            }
            int best = 0;  /* branch-free: which corners pass is data, not a pattern */
            int64_t best_l1 = dn[0] + dn[1] + dn[2];
            double best_w = worst[0];
            for (int c = 1; c < 8; c++) {
                int64_t l1 = (c & 1 ? dd[0] : dn[0]) + (c & 2 ? dd[1] : dn[1]) + (c & 4 ? dd[2] : dn[2]);
                int better = (worst[c] <= limit_sq) & ((l1 < best_l1) | ((l1 == best_l1) & (worst[c] < best_w)));
                best = better ? c : best;
                best_l1 = better ? l1 : best_l1;
                best_w = better ? worst[c] : best_w;
            }
            int code = 0;
            for (int a = 2; a >= 0; a--) {
                int64_t d = best >> a & 1 ? side[a] : 0;
                now[3 * v + a] = n[a] + d;
                res[3 * v + a] = n[a] + d - tp[a];
                code = 3 * code + (int)(d + 1);
            }
            codes[t * rows + v] = (uint8_t)code;
            max_sq = worst[best] > max_sq ? worst[best] : max_sq;
            sum_sq += total[best];
        }
    }
    free(ring);
    stats[0] = max_sq;
    stats[1] = sum_sq;
    return ANIMZ_OK;
}

void animz_move_lattice(void *lattice, int32_t narrow, const uint8_t *codes, int64_t rows, int32_t sign) {
    for (int64_t r = 0; r < rows; r++) {
        int code = codes[r] < 27 ? codes[r] : 13;
        for (int a = 0; a < 3; a++, code /= 3) {  /* code = sum over a of 3^a (offset + 1) */
            int d = sign * (code % 3 - 1);
            if (narrow) ((int32_t *)lattice)[3 * r + a] += d;
            else ((int64_t *)lattice)[3 * r + a] += d;
        }
    }
}

/* One frame of pipeline/rdo.py choose_among (native.h states it). */
int animz_choose_frame(const double *errors, int64_t candidates, const int64_t *offsets, int64_t width,
                       int64_t rows, const int64_t *nearest, const int64_t *prev, const int64_t *back,
                       int32_t temporal_order, const int64_t *order, int32_t spatial, const int64_t *parent,
                       const int64_t *nb_ptr, const int64_t *nb_idx, int64_t *out) {
    int64_t *res = malloc(sizeof(int64_t) * (size_t)((rows > 0 ? rows : 1) * width));
    int64_t *pred = malloc(sizeof(int64_t) * (size_t)(width > 0 ? width : 1));
    if (!res || !pred) { free(res); free(pred); return ANIMZ_E_NOMEM; }
    for (int64_t k = 0; k < rows; k++) {
        int64_t v = order[k];
        const int64_t *n = nearest + v * width;
        for (int64_t a = 0; a < width; a++) {
            int64_t p1 = prev[v * width + a];
            pred[a] = temporal_order == 2 ? 2 * p1 - back[v * width + a] : p1;
            res[v * width + a] = pred[a];  /* the temporal prediction until the row is chosen */
        }
        add_spatial(pred, width, v, res, spatial, parent, nb_ptr, nb_idx);
        const double *e = errors + v * candidates;
        int64_t best = 0, best_l1 = -1;
        for (int64_t c = 0; c < candidates; c++) {
            if (c && !(e[c] <= 1.0)) continue;
            int64_t l1 = 0;
            for (int64_t a = 0; a < width; a++) {
                int64_t d = n[a] + offsets[c * width + a] - pred[a];
                l1 += d < 0 ? -d : d;
            }
            if (best_l1 < 0 || l1 < best_l1 || (l1 == best_l1 && e[c] < e[best])) {
                best = c;
                best_l1 = l1;
            }
        }
        for (int64_t a = 0; a < width; a++) {
            out[v * width + a] = n[a] + offsets[best * width + a];
            res[v * width + a] = out[v * width + a] - res[v * width + a];
        }
    }
    free(res);
    free(pred);
    return ANIMZ_OK;
}

/* A float32 3-vector normalised in float64, as the reference's numpy writes it. */
static void unit_of(const float *f, double *u) {
    double x = f[0], y = f[1], z = f[2];
    double n = sqrt(x * x + y * y + z * z);
    u[0] = x / n;
    u[1] = y / n;
    u[2] = z / n;
}

/* Errors of octahedral candidates (native.h states it). */
void animz_octahedral_errors(const float *values, int64_t rows, const int64_t *member_ptr, const int64_t *members,
                             const int64_t *nearest, int64_t candidates, const int64_t *offsets, int64_t scale,
                             double chord_sq, double *out) {
    for (int64_t r = 0; r < rows; r++) {
        double *e = out + r * candidates;
        const float *first = values + 3 * members[member_ptr[r]];
        for (int64_t c = 0; c < candidates; c++) {
            int64_t a = nearest[2 * r] + offsets[2 * c], b = nearest[2 * r + 1] + offsets[2 * c + 1];
            if (a > scale || a < -scale || b > scale || b < -scale) {
                e[c] = INFINITY;
                continue;
            }
            double px = (double)a / (double)scale, py = (double)b / (double)scale;
            double z = 1.0 - fabs(px) - fabs(py);
            double x = px, y = py;
            if (z < 0) {  /* the lower half, folded over the upper one */
                x = (1.0 - fabs(py)) * (px < 0 ? -1.0 : 1.0);
                y = (1.0 - fabs(px)) * (py < 0 ? -1.0 : 1.0);
            }
            double n = sqrt(x * x + y * y + z * z);
            float dec[3] = {(float)(x / n), (float)(y / n), (float)(z / n)};
            double d[3], u[3];
            unit_of(dec, d);
            double worst = 0.0;
            for (int64_t j = member_ptr[r]; j < member_ptr[r + 1]; j++) {
                const float *v = values + 3 * members[j];
                if (j > member_ptr[r] && v[0] == first[0] && v[1] == first[1] && v[2] == first[2]) continue;
                unit_of(v, u);
                double dx = u[0] - d[0], dy = u[1] - d[1], dz = u[2] - d[2];
                double s = (dx * dx + dy * dy + dz * dz) / chord_sq;
                if (!(s <= DBL_MAX)) { worst = INFINITY; break; }
                if (s > worst) worst = s;
            }
            e[c] = worst;
        }
    }
}
