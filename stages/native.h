/* animz native kernels: the contract of every export (meshoptimizer.h is the model).
 *
 * Conventions, for every function below:
 * - Arrays are flat, C-contiguous, little-endian, with the element counts the comment gives;
 *   the caller (stages/native.py, the only module that loads this library) allocates every
 *   output and checks every input (face indices in range, forests well formed, sizes
 *   consistent), so no kernel validates or allocates what it returns.
 * - A V x 3 array holds vertex v's axes at [3v, 3v+3). "Byte planes" are a zstd-planes
 *   payload without its width byte: `width` planes of `count` bytes, least significant first,
 *   codes zigzag((r << 1) ^ (r >> 63)) in the stream order of the layout.
 * - Codes passed as int32: `axes` 0 fva, 1 avf, 2 afv and `spatial` 0 none, 1 parent, 2 mean,
 *   the indices of stages/layout.py AXES and stages/spatial.py MODES (defined there once);
 *   `forest_order` 1 when the stream's vertices are in forest order.
 * - Results are exactly those of the numpy codecs (same integers, one IEEE double multiply
 *   then a round to float32; built with -std=c99 -fwrapv), so a file is byte-identical with
 *   or without this library (tests/test_native.py).
 * - Functions returning int return ANIMZ_OK or a negative ANIMZ_E_* code; the only failure is
 *   running out of memory for a scratch buffer (then no output is meaningful), except for
 *   animz_forest_from_stream and animz_bytes_from_bits, which check data read from a file
 *   (ANIMZ_E_INVALID).
 *
 * - No sentinel arguments: what a NULL output or a zero width meant before ABI version 11
 *   is a separate export (points or lattice output; planes or cost only).
 */
#ifndef ANIMZ_NATIVE_H
#define ANIMZ_NATIVE_H

#include <stdint.h>

enum { ANIMZ_OK = 0, ANIMZ_E_NOMEM = -1, ANIMZ_E_INVALID = -2 };

/* The ABI version (20: octahedral_errors; 19: choose_lattice, move_lattice, choose_frame; 18: first_equal_columns; 17: first_equal_rows; 16: the `..._frames` quantise, measure and max-abs exports; 15: bit planes; 14: the int32-lattice `...32` encode exports, earlier neighbours, planes to
 * integers and stored forests added; 12: the affine exports), stages/native.py refuses a
 * library whose version differs from its own. */
int animz_native_version(void);

/* Frames 0..upto (0 <= upto <= frames) of a delta/velocity chunk as float32 points
 * round(lattice * step), into out_rows[0..upto] (upto + 1 pointers to V x 3 frames, which
 * may be separate arrays). `planes` (width x count, count = frames * vertices * 3) hold its
 * inter stream; `key` (V x 3) is the lattice of frame 0; `order`, `parent` (V) the spanning
 * forest; `nb_ptr` (V + 1), `nb_idx` the CSR of neighbours in shallower levels (read only
 * when spatial is mean); `temporal_order` 1 or 2. */
int animz_decode_inter_points(const uint8_t *planes, int64_t width, int64_t frames, int64_t vertices,
                              int32_t axes, int32_t forest_order, const int64_t *order,
                              int32_t spatial, const int64_t *parent, const int64_t *nb_ptr,
                              const int64_t *nb_idx, int32_t temporal_order, const int64_t *key,
                              int64_t upto, double step, float *const *out_rows);

/* As animz_decode_inter_points, the lattice into out_lattice ((upto + 1) x V x 3). */
int animz_decode_inter_lattice(const uint8_t *planes, int64_t width, int64_t frames, int64_t vertices,
                               int32_t axes, int32_t forest_order, const int64_t *order,
                               int32_t spatial, const int64_t *parent, const int64_t *nb_ptr,
                               const int64_t *nb_idx, int32_t temporal_order, const int64_t *key,
                               int64_t upto, int64_t *out_lattice);

/* Frame `target` (1 <= target <= frames) alone as float32 points (out_points, V x 3),
 * arguments as animz_decode_inter_points: the residuals before it are summed (none and
 * parent modes are linear), not rebuilt; the mean mode runs frame by frame. */
int animz_decode_frame_points(const uint8_t *planes, int64_t width, int64_t frames, int64_t vertices,
                              int32_t axes, int32_t forest_order, const int64_t *order,
                              int32_t spatial, const int64_t *parent, const int64_t *nb_ptr,
                              const int64_t *nb_idx, int32_t temporal_order, const int64_t *key,
                              int64_t target, double step, float *out_points);

/* As animz_decode_frame_points, the lattice into out_lattice (V x 3). */
int animz_decode_frame_lattice(const uint8_t *planes, int64_t width, int64_t frames, int64_t vertices,
                               int32_t axes, int32_t forest_order, const int64_t *order,
                               int32_t spatial, const int64_t *parent, const int64_t *nb_ptr,
                               const int64_t *nb_idx, int32_t temporal_order, const int64_t *key,
                               int64_t target, int64_t *out_lattice);

/* Frames 0..upto (0 <= upto <= frames) of an affine-predicted chunk (stages/affine_predict.py)
 * as float32 points into out_rows[0..upto], the other arguments as animz_decode_inter_points
 * (no temporal_order): frame t = x + ((A (x - c) + (b << (a_bits - b_bits)) + half) >> a_bits)
 * + residual, x frame t-1, c the floor of the mean of x over the vertex's segment. `labels`
 * (V, each in 0..segments-1), `segments` >= 1, `params` (upto x segments x 3 x 4: rows A | b in
 * fixed point, already summed over time, |value| <= 2^30), 0 <= b_bits <= a_bits <= 24. */
int animz_decode_affine_points(const uint8_t *planes, int64_t width, int64_t frames, int64_t vertices,
                               int32_t axes, int32_t forest_order, const int64_t *order,
                               int32_t spatial, const int64_t *parent, const int64_t *nb_ptr,
                               const int64_t *nb_idx, const int64_t *key, const int32_t *labels,
                               int64_t segments, const int64_t *params, int32_t a_bits, int32_t b_bits,
                               int64_t upto, double step, float *const *out_rows);

/* As animz_decode_affine_points, the lattice into out_lattice ((upto + 1) x V x 3). */
int animz_decode_affine_lattice(const uint8_t *planes, int64_t width, int64_t frames, int64_t vertices,
                                int32_t axes, int32_t forest_order, const int64_t *order,
                                int32_t spatial, const int64_t *parent, const int64_t *nb_ptr,
                                const int64_t *nb_idx, const int64_t *key, const int32_t *labels,
                                int64_t segments, const int64_t *params, int32_t a_bits, int32_t b_bits,
                                int64_t upto, int64_t *out_lattice);

/* Frame `target` (1 <= target <= frames) of an affine chunk alone as float32 points
 * (out_points, V x 3; `params` holds at least `target` frames): each frame's centroids depend
 * on the one before, so the frames before it are rebuilt (not stored). */
int animz_decode_affine_frame_points(const uint8_t *planes, int64_t width, int64_t frames, int64_t vertices,
                                     int32_t axes, int32_t forest_order, const int64_t *order,
                                     int32_t spatial, const int64_t *parent, const int64_t *nb_ptr,
                                     const int64_t *nb_idx, const int64_t *key, const int32_t *labels,
                                     int64_t segments, const int64_t *params, int32_t a_bits, int32_t b_bits,
                                     int64_t target, double step, float *out_points);

/* As animz_decode_affine_frame_points, the lattice into out_lattice (V x 3). */
int animz_decode_affine_frame_lattice(const uint8_t *planes, int64_t width, int64_t frames, int64_t vertices,
                                      int32_t axes, int32_t forest_order, const int64_t *order,
                                      int32_t spatial, const int64_t *parent, const int64_t *nb_ptr,
                                      const int64_t *nb_idx, const int64_t *key, const int32_t *labels,
                                      int64_t segments, const int64_t *params, int32_t a_bits, int32_t b_bits,
                                      int64_t target, int64_t *out_lattice);

/* The keyframe lattice (out: V x 3) from its stream's planes (width x V*3, one frame in the
 * layout): tree-delta undone along the forest (`order`, `parent`; the first `root_count`
 * entries of order are the roots). */
int animz_decode_key(const uint8_t *planes, int64_t width, int64_t vertices, int32_t axes,
                     int32_t forest_order, const int64_t *order, const int64_t *parent,
                     int64_t root_count, int64_t *out);

/* out[j] = rint(points[j] / step) in float64, j < n: UniformQuantizer.encode. */
void animz_quantize(const float *points, int64_t n, double step, int64_t *out);

/* The `...32` variants below take (or give) an int32 lattice: the same values when they fit
 * (the caller checks), widened to int64 before any arithmetic, so the outputs are the same. */
void animz_quantize32(const float *points, int64_t n, double step, int32_t *out);

/* Max Euclidean error and sum of squared errors (float64) of the float32 decoding of
 * `lattice` (rows x 3) with `step` against `points` (rows x 3). */
void animz_measure(const float *points, const int64_t *lattice, int64_t rows, double step,
                   double *max_error, double *sum_sq);
void animz_measure32(const float *points, const int32_t *lattice, int64_t rows, double step,
                     double *max_error, double *sum_sq);

/* The largest |x[j]|, j < n; *finite = 0 when any is NaN or infinite (the value is then
 * meaningless). */
double animz_max_abs(const float *x, int64_t n, int32_t *finite);

/* The `..._frames` variants: the points as `count` separate frames (`frames`: count pointers
 * to n floats, n = vertices x 3), the lattice (count x n) as one array; the same results as
 * the frames stacked into one array (the max over frames; one sum, frame after frame). */
void animz_quantize_frames32(const float *const *frames, int64_t count, int64_t n, double step, int32_t *out);
void animz_measure_frames32(const float *const *frames, const int32_t *lattice, int64_t count, int64_t vertices,
                            double step, double *max_error, double *sum_sq);
double animz_max_abs_frames(const float *const *frames, int64_t count, int64_t n, int32_t *finite);

/* The inter stream of `frames` + 1 lattice frames (V x 3 each), arguments as
 * animz_decode_inter_points (`temporal_order` 0: `lattice` holds `frames` rows of temporal
 * residuals already, as the affine predictor gives them): the low `width` bytes of every
 * code into `planes` (width x frames*V*3), *max_code the largest code (when it needs more
 * than `width` bytes the planes are incomplete: call again wider) and *cost the sum of the
 * codes' bit lengths. */
int animz_encode_inter_planes(const int64_t *lattice, int64_t frames, int64_t vertices,
                              int32_t temporal_order, int32_t spatial, const int64_t *order,
                              const int64_t *parent, const int64_t *nb_ptr, const int64_t *nb_idx,
                              int32_t axes, int32_t forest_order, int64_t width, uint8_t *planes,
                              uint64_t *max_code, int64_t *cost);
int animz_encode_inter_planes32(const int32_t *lattice, int64_t frames, int64_t vertices,
                                int32_t temporal_order, int32_t spatial, const int64_t *order,
                                const int64_t *parent, const int64_t *nb_ptr, const int64_t *nb_idx,
                                int32_t axes, int32_t forest_order, int64_t width, uint8_t *planes,
                                uint64_t *max_code, int64_t *cost);

/* *max_code and *cost of animz_encode_inter_planes without writing planes (no layout
 * changes them): the plan search's estimate. */
int animz_inter_cost(const int64_t *lattice, int64_t frames, int64_t vertices, int32_t temporal_order,
                     int32_t spatial, const int64_t *order, const int64_t *parent, const int64_t *nb_ptr,
                     const int64_t *nb_idx, uint64_t *max_code, int64_t *cost);
int animz_inter_cost32(const int32_t *lattice, int64_t frames, int64_t vertices, int32_t temporal_order,
                       int32_t spatial, const int64_t *order, const int64_t *parent, const int64_t *nb_ptr,
                       const int64_t *nb_idx, uint64_t *max_code, int64_t *cost);

/* Keyframe-decision bit costs of `now` after `prev` (V x 3 float32, put on the lattice as
 * rint(x * inverse_step)) over every `stride`-th vertex and the `root_count` roots: delta then
 * parent-spatial (*inter_cost) and tree-delta (*intra_cost). */
void animz_cut_costs(const float *now, const float *prev, int64_t vertices, int64_t stride,
                     double inverse_step, const int64_t *parent, const int64_t *roots,
                     int64_t root_count, int64_t *inter_cost, int64_t *intra_cost);

/* The polygon edge graph as CSR with distinct neighbours, each row in the order they are
 * first listed by the faces (not sorted): `indptr` (V + 1),
 * `indices` (room for 2 x the number of face vertices). Returns the number of neighbours
 * stored, or ANIMZ_E_NOMEM. */
int64_t animz_edge_csr(const int64_t *face_counts, int64_t faces, const int64_t *face_indices,
                       int64_t vertices, int64_t *indptr, int64_t *indices);

/* For each of `count` rows of `row_bytes` bytes (`rows`, back to back), the index of the first
 * row with the same bytes into first[i] (i itself for a row seen first): exact comparison,
 * through a hash table. Returns how many rows repeat an earlier one, or ANIMZ_E_NOMEM. */
int64_t animz_first_equal_rows(const uint8_t *rows, int64_t count, int64_t row_bytes, int64_t *first);

/* first_equal_rows over trajectories: `lattice` is `frames` frames of `vertices` rows of
 * `row_bytes` bytes; for each of the `count` vertices `candidates[i]`, first[i] = the smallest
 * j such that candidate j's rows equal candidate i's in every frame (i itself for the first).
 * Returns how many repeat an earlier one, or ANIMZ_E_NOMEM. */
int64_t animz_first_equal_columns(const uint8_t *lattice, int64_t frames, int64_t vertices, int64_t row_bytes,
                                  const int64_t *candidates, int64_t count, int64_t *first);

/* The CSR rows of `indptr`/`indices` (V + 1, the edge graph) kept where depth[w] < depth[v]
 * (`depth`: V, the forest level of each vertex): the neighbours the mean spatial mode reads.
 * `out_ptr` (V + 1), `out_idx` (room for indptr[V]). Returns the number kept. */
int64_t animz_earlier_neighbours(const int64_t *indptr, const int64_t *indices, int64_t vertices,
                                 const int64_t *depth, int64_t *out_ptr, int64_t *out_idx);

/* Bit planes of one byte plane (zstd-bitplanes), `count` >= 0: `count` bytes in, 8 planes of
 * ceil(count / 8) bytes out (plane k at bits[k * ceil(count / 8)]), least significant bit
 * first; bit i of byte j of plane k is bit k of bytes[8j + i], zero past `count`. */
void animz_bits_from_bytes(const uint8_t *bytes, int64_t count, uint8_t *bits);

/* The inverse, reading data from a file: 8 planes of ceil(count / 8) bytes -> `count` bytes.
 * Returns ANIMZ_OK, or ANIMZ_E_INVALID when a padding bit past `count` is set (the bytes are
 * written either way). */
int64_t animz_bytes_from_bits(const uint8_t *bits, int64_t count, uint8_t *bytes);

/* The `count` integers of a zstd-planes payload (`width` planes of `count` bytes, least
 * significant first), unzigzagged into out (count): ZstdResidualCodec.decode. */
void animz_unzigzag_planes(const uint8_t *planes, int64_t width, int64_t count, int64_t *out);

/* A stored forest from its stream's integers (`levels` + 2 x `vertices`: level sizes, order
 * deltas, parent-position deltas; FORMAT.md 1.2): `order`, `parent` (V), `level_ends`
 * (levels). Returns ANIMZ_OK, ANIMZ_E_INVALID (not a permutation, a parent outside the level
 * before, sizes not covering the vertices) or ANIMZ_E_NOMEM. */
int animz_forest_from_stream(const int64_t *values, int64_t levels, int64_t vertices, int64_t *order,
                             int64_t *parent, int64_t *level_ends);

/* The breadth-first spanning forest of a CSR graph (FORMAT.md, "Spanning forest"): `parent`
 * (V, -1 for roots), `order` (V, level after level, each ascending), `level_ends` (room for
 * V + 1 offsets). Returns the number of levels, or ANIMZ_E_NOMEM. */
int64_t animz_spanning_forest(const int64_t *indptr, const int64_t *indices, int64_t vertices,
                              int64_t *parent, int64_t *order, int64_t *level_ends);

/* The lattice points of frames 1..count-1 that keep every member point of a row within the
 * bound (the float32 decoding's squared Euclidean error, summed over axes 0, 1 then 2,
 * <= limit_sq) and are nearest, in L1, to the row's prediction under (temporal_order 1 or 2,
 * spatial 0 none, 1 parent, 2 mean) from the points already chosen, frame by frame and row
 * by row in forest `order`. `lattice` (count x rows x 3, int32 when `narrow`, else int64)
 * holds the nearest points n; the candidates are the 8 corners of each axis' n and its
 * neighbour on the side of the row's first member point (n + 1 when the point >= n's
 * decoding, else n - 1; corner c takes the neighbour on axis a when bit a of c is set), the nearest corner
 * always allowed; ties go to the smaller worst error, then the lower corner. Frame 0 is n.
 * Out: codes[t * rows + v] = sum over a of 3^a (chosen - n + 1) (13: n itself; count x rows),
 * stats[0] the largest squared error of a member point over frames 1.., stats[1] their sum
 * (frame by frame, rows in `order`, members in order). `frames`: count pointers to point
 * arrays; `member_ptr` (rows + 1) and `members`: the point rows of each lattice row (a welded
 * row has several). pipeline/rdo.py is the reference. Returns ANIMZ_OK or ANIMZ_E_NOMEM. */
int animz_choose_lattice(const float *const *frames, int64_t count, int64_t rows, double step, double limit_sq,
                         const int64_t *member_ptr, const int64_t *members, const int64_t *order, int32_t spatial,
                         const int64_t *parent, const int64_t *nb_ptr, const int64_t *nb_idx,
                         int32_t temporal_order, const void *lattice, int32_t narrow, uint8_t *codes,
                         double *stats);

/* `rows` rows of 3 (int32 when `narrow`, else int64) moved by `sign` (1 or -1) times the
 * offsets of their codes (animz_choose_lattice's; a code above 26 is taken as 13: no move). */
void animz_move_lattice(void *lattice, int32_t narrow, const uint8_t *codes, int64_t rows, int32_t sign);

/* One frame of the choice among `candidates` lattice points a row (pipeline/rdo.py
 * choose_among, any width): row v's candidates are nearest[v] + offsets[c] (offsets:
 * candidates x width, offset 0 all zeros), allowed where errors[v * candidates + c] <= 1 (the
 * nearest always); in forest `order`, each row keeps the allowed one nearest in L1 to its
 * prediction: the temporal one from the chosen frames prev (t-1) and back (t-2, read for
 * temporal_order 2 only) plus the spatial one (0 none, 1 parent, 2 mean) from the rows chosen
 * before it in this frame; ties go to the smaller error, then the lower candidate. All
 * arrays rows x width int64 but errors (rows x candidates); the frame into `out`.
 * Returns ANIMZ_OK or ANIMZ_E_NOMEM. */
int animz_choose_frame(const double *errors, int64_t candidates, const int64_t *offsets, int64_t width,
                       int64_t rows, const int64_t *nearest, const int64_t *prev, const int64_t *back,
                       int32_t temporal_order, const int64_t *order, int32_t spatial, const int64_t *parent,
                       const int64_t *nb_ptr, const int64_t *nb_idx, int64_t *out);

/* The errors animz_choose_frame reads for one frame of octahedral unit vectors
 * (pipeline/rdo.py octahedral_errors is the reference): row r's candidates are
 * nearest[r] + offsets[c] (int64, 2 a row; offsets: candidates x 2), each decoded as
 * stages/octahedral.py does (float64 directions rounded to float32); its error is the largest
 * squared chord between a normalised float32 value of the row (values[members[j]] for j in
 * member_ptr[r] .. member_ptr[r + 1], 3 floats each) and the normalised candidate, over
 * `chord_sq` (the bound's); a value equal to the row's first is not measured again. A
 * candidate off the square (|coordinate| > scale), a non-finite error: INFINITY. `out`: rows
 * x candidates. */
void animz_octahedral_errors(const float *values, int64_t rows, const int64_t *member_ptr, const int64_t *members,
                             const int64_t *nearest, int64_t candidates, const int64_t *offsets, int64_t scale,
                             double chord_sq, double *out);

#endif
