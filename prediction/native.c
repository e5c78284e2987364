/* Masked softmax attention over summed key / value terms, in one pass, and the layer norm of
   short rows (float32, CPU).

   The kernel of prediction/native_attention.py. For every query row o (an index over the
   P outer dims) and head h:

       score[s] = q[o, h, :] . sum_t key_t[o, s, h, :]       (s with mask[o, s] true)
       out[o, h, :] = sum_s softmax(score)[s] * sum_t value_t[o, s, h, :]

   and out[o, h, :] = 0 where no s is unmasked. Every input is addressed by element strides
   (a stride of 0 broadcasts), so the terms are read where they lie: no summed key, score or
   weight tensor is written. A term may instead be read through a table of cells (int64, its
   own strides over the outer dims and the source): source s of row o of such a term starts at
   cell cells[o, s] times the term's row stride, plus its strides over the outer dims the
   table does not index (the rows of a ring buffer, never gathered into a tensor). The head dim
   must be contiguous (stride 1) in every input; the output is contiguous [outer..., H, D].

   Built with -ffast-math where the compiler allows (the sums reassociated, the exponential
   vectorised); inputs are assumed finite. */

#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>

#define MAX_TERMS 4
#define MAX_OUTER 12

/* One call's inputs. Strides are in elements: q_strides [P + 1] (outer dims, head);
   key_strides / value_strides [terms][P + 2] (outer dims, source, head); mask_strides
   [P + 1] (outer dims, source). cells [terms]: NULL for a term read through its strides,
   else its table of cells, with cell_strides [terms][P + 1] (outer dims, source) and
   key_rows / value_rows [terms] the elements from one cell to the next. */
typedef struct {
  int64_t outer_dims, sources, heads;
  const int64_t *outer;
  const float *q;
  const int64_t *q_strides;
  const float *const *keys;
  const float *const *values;
  const int64_t *key_strides;
  const int64_t *value_strides;
  const uint8_t *mask; /* NULL: every source attends */
  const int64_t *mask_strides;
  const int64_t *const *cells;
  const int64_t *cell_strides;
  const int64_t *key_rows;
  const int64_t *value_rows;
  float *out;
} Call;

/* The attention of every row, with head dim D, T terms and the terms read through cells in
   bit mask I (constants where it is inlined, so the loops over D vectorise and the tests of I
   fold away). scores and keep are scratch rows of S floats. */
static inline __attribute__((always_inline)) void attend_rows(const Call *c,
                                                              float *restrict scores,
                                                              float *restrict keep,
                                                              const int64_t D, const int64_t T,
                                                              const int64_t I) {
  const int64_t P = c->outer_dims, S = c->sources, H = c->heads;
  const int64_t width = P + 2; /* strides per term */
  int64_t key_source[MAX_TERMS], key_head[MAX_TERMS];
  int64_t value_source[MAX_TERMS], value_head[MAX_TERMS], cell_source[MAX_TERMS];
  for (int64_t t = 0; t < T; ++t) {
    key_source[t] = c->key_strides[t * width + P];
    key_head[t] = c->key_strides[t * width + P + 1];
    value_source[t] = c->value_strides[t * width + P];
    value_head[t] = c->value_strides[t * width + P + 1];
    cell_source[t] = (I >> t) & 1 ? c->cell_strides[t * (P + 1) + P] : 0;
  }
  const int64_t mask_step = c->mask ? c->mask_strides[P] : 0;
  int64_t index[MAX_OUTER] = {0};
  int64_t rows = 1;
  for (int64_t p = 0; p < P; ++p) rows *= c->outer[p];
  for (int64_t o = 0; o < rows; ++o) {
    int64_t q_at = 0, mask_at = 0, key_at[MAX_TERMS] = {0}, value_at[MAX_TERMS] = {0};
    int64_t cell_at[MAX_TERMS] = {0};
    for (int64_t p = 0; p < P; ++p) {
      const int64_t i = index[p];
      if (i == 0) continue;
      q_at += i * c->q_strides[p];
      if (c->mask) mask_at += i * c->mask_strides[p];
      for (int64_t t = 0; t < T; ++t) {
        key_at[t] += i * c->key_strides[t * width + p];
        value_at[t] += i * c->value_strides[t * width + p];
        if ((I >> t) & 1) cell_at[t] += i * c->cell_strides[t * (P + 1) + p];
      }
    }
    const int64_t *cell_row[MAX_TERMS];
    for (int64_t t = 0; t < T; ++t) cell_row[t] = (I >> t) & 1 ? c->cells[t] + cell_at[t] : NULL;
    const uint8_t *mask = c->mask ? c->mask + mask_at : NULL;
    for (int64_t h = 0; h < H; ++h) {
      const float *key_base[MAX_TERMS], *value_base[MAX_TERMS];
      for (int64_t t = 0; t < T; ++t) {
        key_base[t] = c->keys[t] + key_at[t] + h * key_head[t];
        value_base[t] = c->values[t] + value_at[t] + h * value_head[t];
      }
      const float *restrict query = c->q + q_at + h * c->q_strides[P];
      float top = -FLT_MAX;
      int attended = 0;
      for (int64_t s = 0; s < S; ++s) {
        if (mask && !mask[s * mask_step]) {
          scores[s] = 0.f;
          keep[s] = 0.f;
          continue;
        }
        float key[D];
        for (int64_t e = 0; e < D; ++e) key[e] = 0.f;
        for (int64_t t = 0; t < T; ++t) {
          const float *restrict term =
              key_base[t] + ((I >> t) & 1 ? cell_row[t][s * cell_source[t]] * c->key_rows[t]
                                          : s * key_source[t]);
          for (int64_t e = 0; e < D; ++e) key[e] += term[e];
        }
        float score = 0.f;
        for (int64_t e = 0; e < D; ++e) score += query[e] * key[e];
        scores[s] = score;
        keep[s] = 1.f;
        top = score > top ? score : top;
        attended = 1;
      }
      float result[D];
      for (int64_t e = 0; e < D; ++e) result[e] = 0.f;
      if (attended) {
        /* a masked source weighs 0, one 87 below the top at most 1.6e-38 (the clamp keeps the
           exponential off its slow underflow path) */
        float total = 0.f;
        for (int64_t s = 0; s < S; ++s) {
          const float below = scores[s] - top;
          const float weight = expf(below > -87.f ? below : -87.f) * keep[s];
          scores[s] = weight;
          total += weight;
        }
        const float scale = 1.f / total;
        for (int64_t s = 0; s < S; ++s) {
          const float weight = scores[s] * scale;
          for (int64_t t = 0; t < T; ++t) {
            const float *restrict term =
                value_base[t] + ((I >> t) & 1 ? cell_row[t][s * cell_source[t]] * c->value_rows[t]
                                              : s * value_source[t]);
            for (int64_t e = 0; e < D; ++e) result[e] += weight * term[e];
          }
        }
      }
      float *out = c->out + (o * H + h) * D;
      for (int64_t e = 0; e < D; ++e) out[e] = result[e];
    }
    for (int64_t p = P - 1; p >= 0; --p) { /* next row, last outer dim fastest */
      if (++index[p] < c->outer[p]) break;
      index[p] = 0;
    }
  }
}

/* Returns 0, or 1 (too many terms or outer dims), 2 (out of memory). */
int hpnet_attend(int64_t outer_dims, const int64_t *outer, int64_t sources, int64_t heads,
                 int64_t head_dim, const float *q, const int64_t *q_strides, int64_t terms,
                 const float *const *keys, const int64_t *key_strides, const float *const *values,
                 const int64_t *value_strides, const uint8_t *mask, const int64_t *mask_strides,
                 const int64_t *const *cells, const int64_t *cell_strides,
                 const int64_t *key_rows, const int64_t *value_rows, float *out) {
  if (terms < 1 || terms > MAX_TERMS || outer_dims > MAX_OUTER) return 1;
  const Call call = {.outer_dims = outer_dims,
                     .sources = sources,
                     .heads = heads,
                     .outer = outer,
                     .q = q,
                     .q_strides = q_strides,
                     .keys = keys,
                     .values = values,
                     .key_strides = key_strides,
                     .value_strides = value_strides,
                     .mask = mask,
                     .mask_strides = mask_strides,
                     .cells = cells,
                     .cell_strides = cell_strides,
                     .key_rows = key_rows,
                     .value_rows = value_rows,
                     .out = out};
  int64_t indirect = 0; /* bit t: term t is read through cells */
  for (int64_t t = 0; t < terms; ++t)
    if (cells[t]) indirect |= (int64_t)1 << t;
  const int64_t row = sources > 0 ? sources : 1;
  float *scores = malloc(2 * sizeof(float) * row);
  if (!scores) return 2;
  float *keep = scores + row;
  /* the head dims and terms of the shipped configurations (the historical prediction
     attention's node term read from the ring buffers), then any */
  if (head_dim == 8 && terms == 1 && !indirect) attend_rows(&call, scores, keep, 8, 1, 0);
  else if (head_dim == 8 && terms == 2 && !indirect) attend_rows(&call, scores, keep, 8, 2, 0);
  else if (head_dim == 8 && terms == 2 && indirect == 2)
    attend_rows(&call, scores, keep, 8, 2, 2);
  else if (head_dim == 16 && terms == 1 && !indirect) attend_rows(&call, scores, keep, 16, 1, 0);
  else if (head_dim == 16 && terms == 2 && !indirect) attend_rows(&call, scores, keep, 16, 2, 0);
  else if (head_dim == 16 && terms == 2 && indirect == 2)
    attend_rows(&call, scores, keep, 16, 2, 2);
  else attend_rows(&call, scores, keep, head_dim, terms, indirect);
  free(scores);
  return 0;
}

/* Layer norm over the last dim D of contiguous rows (float32): out = (x - mean) / sqrt(var +
   eps) * weight + bias, the variance biased (over D), weight and bias NULL for the
   normalisation alone. PyTorch's CPU layer norm spends about 50 ns a row on rows as short as
   the small configuration's (D = 32); this loop, with D a constant, a quarter to two fifths of
   that. */
static inline __attribute__((always_inline)) void norm_rows(int64_t rows, const float *x,
                                                            const float *weight,
                                                            const float *bias, float eps,
                                                            float *out, const int64_t D) {
  for (int64_t r = 0; r < rows; ++r) {
    const float *restrict row = x + r * D;
    float *restrict o = out + r * D;
    float sum = 0.f;
    for (int64_t e = 0; e < D; ++e) sum += row[e];
    const float mean = sum / (float)D;
    float squares = 0.f;
    for (int64_t e = 0; e < D; ++e) {
      const float centred = row[e] - mean;
      squares += centred * centred;
    }
    const float scale = 1.f / sqrtf(squares / (float)D + eps);
    if (weight)
      for (int64_t e = 0; e < D; ++e) o[e] = (row[e] - mean) * scale * weight[e] + bias[e];
    else
      for (int64_t e = 0; e < D; ++e) o[e] = (row[e] - mean) * scale;
  }
}

/* Returns 0. */
int hpnet_layer_norm(int64_t rows, int64_t dim, const float *x, const float *weight,
                     const float *bias, float eps, float *out) {
  /* the hidden dims of the shipped configurations, then any */
  if (dim == 32) norm_rows(rows, x, weight, bias, eps, out, 32);
  else if (dim == 128) norm_rows(rows, x, weight, bias, eps, out, 128);
  else norm_rows(rows, x, weight, bias, eps, out, dim);
  return 0;
}
