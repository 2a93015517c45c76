/* animz native kernels: the hot loops of chunk decoding (and encoding), fused.
 *
 * Plain C99 with no Python API, loaded with ctypes (stages/native.py). Every kernel computes
 * exactly what the numpy reference path computes (same integer arithmetic, one IEEE double
 * multiply then a round to float32), so files decode to the same bytes with or without it;
 * tests/test_native.py checks that on random inputs.
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

enum { AXES_FVA = 0, AXES_AVF = 1, AXES_AFV = 2 };
enum { SPATIAL_NONE = 0, SPATIAL_PARENT = 1, SPATIAL_MEAN = 2 };

static inline int64_t unzigzag(uint64_t c) { return (int64_t)(c >> 1) ^ -(int64_t)(c & 1); }

static inline int64_t floor_div(int64_t n, int64_t d) {  /* d > 0, as numpy's floor_divide */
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

#define BLOCK 256  /* stream vertices per tile: a tile's frames stay in cache between axes */

/* Byte planes (width x count, count = frames*vertices*3, stream order of the layout) ->
 * residuals[f][v][a] (int64, vertex order of the mesh) for frames 0..upto-1, tile by tile. */
static void planes_to_residuals(const uint8_t *planes, int64_t width, int64_t frames,
                                int64_t vertices, int axes, int forest_order,
                                const int64_t *order, int64_t upto, int64_t *out) {
    int64_t count = frames * vertices * 3, s_f, s_v, s_a;
    layout_strides(axes, frames, vertices, &s_f, &s_v, &s_a);
    for (int64_t p0 = 0; p0 < vertices; p0 += BLOCK) {
        int64_t p1 = p0 + BLOCK < vertices ? p0 + BLOCK : vertices;
        for (int64_t a = 0; a < 3; a++)
            for (int64_t p = p0; p < p1; p++) {
                int64_t v = forest_order ? order[p] : p, base = a * s_a + p * s_v;
                int64_t *dst = out + v * 3 + a;
                for (int64_t f = 0; f < upto; f++)
                    dst[f * vertices * 3] = unzigzag(read_code(planes, width, count, base + f * s_f));
            }
    }
}

/* Spatial mode none: vertices are independent, so each (vertex, axis) runs through time on
 * its own: residual, temporal sum, dequantisation and store in one pass, no buffer. */
static void decode_independent(const uint8_t *planes, int64_t width, int64_t frames,
                               int64_t vertices, int axes, int forest_order, const int64_t *order,
                               int temporal_order, const int64_t *key, int64_t upto,
                               double step, float *out_points, int64_t *out_lattice) {
    int64_t count = frames * vertices * 3, n = vertices * 3, s_f, s_v, s_a;
    layout_strides(axes, frames, vertices, &s_f, &s_v, &s_a);
    for (int64_t p0 = 0; p0 < vertices; p0 += BLOCK) {
        int64_t p1 = p0 + BLOCK < vertices ? p0 + BLOCK : vertices;
        for (int64_t a = 0; a < 3; a++)
            for (int64_t p = p0; p < p1; p++) {
                int64_t v = forest_order ? order[p] : p, base = a * s_a + p * s_v, j = v * 3 + a;
                int64_t pos = key[j], vel = 0;
                if (out_points) {
                    float *o = out_points + j;
                    o[0] = (float)((double)pos * step);
                    for (int64_t f = 0; f < upto; f++) {
                        int64_t r = unzigzag(read_code(planes, width, count, base + f * s_f));
                        if (temporal_order == 2) { vel += r; pos += vel; } else pos += r;
                        o[(f + 1) * n] = (float)((double)pos * step);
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
 * Output either float32 points (step > 0: lattice * step, rounded to float32) into out_points,
 * or lattice values into out_lattice; both (upto + 1) x vertices x 3.
 * Returns 0, or -1 when memory runs out. */
int animz_decode_inter(const uint8_t *planes, int64_t width, int64_t frames, int64_t vertices,
                       int32_t axes, int32_t forest_order, const int64_t *order,
                       int32_t spatial, const int64_t *parent, const int64_t *nb_ptr,
                       const int64_t *nb_idx, int32_t temporal_order, const int64_t *key,
                       int64_t upto, double step, float *out_points, int64_t *out_lattice) {
    int64_t n = vertices * 3;
    if (spatial == SPATIAL_NONE) {
        decode_independent(planes, width, frames, vertices, axes, forest_order, order,
                           temporal_order, key, upto, step, out_points, out_lattice);
        return 0;
    }
    int64_t *res = malloc(sizeof(int64_t) * (size_t)(upto > 0 ? upto * n : 1));
    int64_t *pos = malloc(sizeof(int64_t) * (size_t)(n > 0 ? n : 1));
    int64_t *vel = calloc((size_t)(n > 0 ? n : 1), sizeof(int64_t));
    if (!res || !pos || !vel) { free(res); free(pos); free(vel); return -1; }
    planes_to_residuals(planes, width, frames, vertices, axes, forest_order, order, upto, res);
    memcpy(pos, key, sizeof(int64_t) * (size_t)n);
    for (int64_t f = 0; f <= upto; f++) {
        if (f > 0) {
            int64_t *x = res + (f - 1) * n;
            undo_spatial(x, vertices, spatial, order, parent, nb_ptr, nb_idx);
            if (temporal_order == 2)
                for (int64_t j = 0; j < n; j++) { vel[j] += x[j]; pos[j] += vel[j]; }
            else
                for (int64_t j = 0; j < n; j++) pos[j] += x[j];
        }
        if (out_points) {
            float *o = out_points + f * n;
            for (int64_t j = 0; j < n; j++) o[j] = (float)((double)pos[j] * step);
        } else {
            memcpy(out_lattice + f * n, pos, sizeof(int64_t) * (size_t)n);
        }
    }
    free(res); free(pos); free(vel);
    return 0;
}

/* Bumped whenever a kernel's signature or meaning changes; the loader refuses a stale build. */
int animz_native_version(void) { return 1; }
