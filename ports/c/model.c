/* The model's layers as plain functions, and the forward pass (see model.h).
 *
 * Each layer is one function over flat float32 arrays, its equation above it, the shapes of
 * its arguments named; the forward pass at the bottom wires them as mmtp.reference does
 * (paper, Fig. 1). Two choices differ from the reference's arithmetic, not its function
 * (the torch production model makes the same two):
 *   - attention is folded: the key and value projections are applied to the query and to
 *     the attention-weighted sum of the keys instead of to every key (attention_forward);
 *   - the map encoder's fusion layer is split into its per-waypoint and per-lane parts.
 * Every sum runs in the same order whatever the batch, so a sample's outputs do not depend
 * on the batch it is in, bit for bit.
 */
#include "model.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#ifdef __clang__
#pragma STDC FP_CONTRACT OFF  /* a * b + c stays two roundings (GCC does so in ISO C mode) */
#endif

/* ---- configuration ------------------------------------------------------------------------- */

static int int_field(const json_value *json, const char *name, int lo, int *out, char *err, size_t err_size) {
    long long v;
    if (json_integer(json_get(json, name), lo, 1 << 24, &v)) {
        snprintf(err, err_size, "config: \"%s\" must be an integer in [%d, 2^24]", name, lo);
        return -1;
    }
    *out = (int)v;
    return 0;
}

static int int_list(const json_value *json, const char *name, int *out, int *count, char *err, size_t err_size) {
    const json_value *list = json_get(json, name);
    size_t i;
    long long v;
    if (!list || list->type != JSON_ARRAY || list->length < 1 || list->length > MMTP_MAX_HIDDEN) {
        snprintf(err, err_size, "config: \"%s\" must be a list of 1 to %d integers", name, MMTP_MAX_HIDDEN);
        return -1;
    }
    for (i = 0; i < list->length; i++) {
        if (json_integer(&list->items[i], 1, 1 << 24, &v)) {
            snprintf(err, err_size, "config: \"%s\" must hold integers >= 1", name);
            return -1;
        }
        out[i] = (int)v;
    }
    *count = (int)list->length;
    return 0;
}

int mmtp_config_from_json(const json_value *json, mmtp_config *c, char *err, size_t err_size) {
    const json_value *eps = json_get(json, "layer_norm_eps");
    int i;
    memset(c, 0, sizeof *c);
    if (!json || json->type != JSON_OBJECT) { snprintf(err, err_size, "config: expected a JSON object"); return -1; }
    if (int_field(json, "history_steps", 1, &c->history_steps, err, err_size)
        || int_field(json, "future_steps", 1, &c->future_steps, err, err_size)
        || int_field(json, "num_modes", 1, &c->num_modes, err, err_size)
        || int_field(json, "agent_state_dim", 2, &c->agent_state_dim, err, err_size)
        || int_field(json, "waypoint_dim", 2, &c->waypoint_dim, err, err_size)
        || int_field(json, "embed_dim", 1, &c->embed_dim, err, err_size)
        || int_field(json, "ffn_dim", 1, &c->ffn_dim, err, err_size)
        || int_field(json, "num_heads", 1, &c->num_heads, err, err_size)
        || int_field(json, "head_dim", 1, &c->head_dim, err, err_size)
        || int_field(json, "conv_channels", 1, &c->conv_channels, err, err_size)
        || int_field(json, "conv_kernel", 1, &c->conv_kernel, err, err_size)
        || int_field(json, "waypoint_hidden", 1, &c->waypoint_hidden, err, err_size)
        || int_field(json, "lane_attribute_hidden", 1, &c->lane_attribute_hidden, err, err_size)
        || int_list(json, "lane_attribute_classes", c->attribute_classes, &c->num_attributes, err, err_size)
        || int_list(json, "decoder_hidden", c->decoder_hidden, &c->num_decoder_hidden, err, err_size))
        return -1;
    if (c->conv_kernel > c->history_steps) {
        snprintf(err, err_size, "config: conv_kernel %d is longer than history_steps %d", c->conv_kernel,
                 c->history_steps);
        return -1;
    }
    if (!eps || eps->type != JSON_NUMBER || !(eps->number > 0) || !isfinite(eps->number)) {
        snprintf(err, err_size, "config: \"layer_norm_eps\" must be a number > 0");
        return -1;
    }
    c->layer_norm_eps = (float)eps->number;
    for (i = 0, c->attribute_dim = 0; i < c->num_attributes; i++) c->attribute_dim += c->attribute_classes[i];
    return 0;
}

/* ---- canonical weights --------------------------------------------------------------------- */

static void add(mmtp_weights *w, const char *name, int ndim, int d0, int d1, int d2) {
    mmtp_parameter *p = &w->parameters[w->num_parameters++];
    snprintf(p->name, sizeof p->name, "%s", name);
    p->ndim = ndim;
    p->shape[0] = d0; p->shape[1] = d1; p->shape[2] = d2;
    p->count = (size_t)d0 * (ndim > 1 ? (size_t)d1 : 1) * (ndim > 2 ? (size_t)d2 : 1);
    p->offset = w->total;
    w->total += p->count;
}

static void add_dense(mmtp_weights *w, const char *prefix, int d_in, int d_out) {
    char name[64];
    snprintf(name, sizeof name, "%s.weight", prefix);
    add(w, name, 2, d_in, d_out, 0);
    snprintf(name, sizeof name, "%s.bias", prefix);
    add(w, name, 1, d_out, 0, 0);
}

static void add_block(mmtp_weights *w, const char *prefix, int width, int with_output) {
    const mmtp_config *c = &w->config;
    const char *projections[] = {"query", "key", "value", "output"};
    char name[64];
    int i;
    for (i = 0; i < (with_output ? 4 : 3); i++) {
        snprintf(name, sizeof name, "%s.attention.%s", prefix, projections[i]);
        if (i < 3) add_dense(w, name, c->embed_dim, width);
        else add_dense(w, name, width, c->embed_dim);
    }
    snprintf(name, sizeof name, "%s.norm1.weight", prefix); add(w, name, 1, c->embed_dim, 0, 0);
    snprintf(name, sizeof name, "%s.norm1.bias", prefix); add(w, name, 1, c->embed_dim, 0, 0);
    snprintf(name, sizeof name, "%s.ffn.hidden", prefix); add_dense(w, name, c->embed_dim, c->ffn_dim);
    snprintf(name, sizeof name, "%s.ffn.output", prefix); add_dense(w, name, c->ffn_dim, c->embed_dim);
    snprintf(name, sizeof name, "%s.norm2.weight", prefix); add(w, name, 1, c->embed_dim, 0, 0);
    snprintf(name, sizeof name, "%s.norm2.bias", prefix); add(w, name, 1, c->embed_dim, 0, 0);
}

static void add_mlp(mmtp_weights *w, const char *prefix, int d_out) {
    const mmtp_config *c = &w->config;
    char name[64];
    int i, d_in = 3 * c->embed_dim;
    for (i = 0; i <= c->num_decoder_hidden; i++) {
        int width = i < c->num_decoder_hidden ? c->decoder_hidden[i] : d_out;
        snprintf(name, sizeof name, "%s.layers.%d", prefix, i);
        add_dense(w, name, d_in, width);
        d_in = width;
    }
}

static const float *at(const mmtp_weights *w, int *index) { return w->memory + w->parameters[(*index)++].offset; }

static dense next_dense(const mmtp_weights *w, int *index) {
    dense d;
    d.weight = at(w, index);
    d.bias = at(w, index);
    return d;
}

static void point_block(const mmtp_weights *w, int *index, encoder_block *block, int with_output) {
    block->query = next_dense(w, index);
    block->key = next_dense(w, index);
    block->value = next_dense(w, index);
    if (with_output) block->output = next_dense(w, index);
    block->norm1_gamma = at(w, index);
    block->norm1_beta = at(w, index);
    block->ffn_hidden = next_dense(w, index);
    block->ffn_output = next_dense(w, index);
    block->norm2_gamma = at(w, index);
    block->norm2_beta = at(w, index);
}

int mmtp_weights_init(mmtp_weights *w, const mmtp_config *c) {
    int e = c->embed_dim, index = 0, i;
    memset(w, 0, sizeof *w);
    w->config = *c;
    /* the canonical order of mmtp.spec.weights.parameter_shapes */
    add(w, "agent_encoder.conv.weight", 3, c->conv_kernel, c->agent_state_dim, c->conv_channels);
    add(w, "agent_encoder.conv.bias", 1, c->conv_channels, 0, 0);
    add(w, "agent_encoder.lstm.input_weight", 2, c->conv_channels, 4 * e, 0);
    add(w, "agent_encoder.lstm.recurrent_weight", 2, e, 4 * e, 0);
    add(w, "agent_encoder.lstm.bias", 1, 4 * e, 0, 0);
    add_dense(w, "map_encoder.waypoint", c->waypoint_dim, c->waypoint_hidden);
    add_dense(w, "map_encoder.lane_attributes", c->attribute_dim, c->lane_attribute_hidden);
    add_dense(w, "map_encoder.fusion", 2 * c->waypoint_hidden + c->lane_attribute_hidden, e);
    add_block(w, "agent_agent", c->num_heads * c->head_dim, 1);
    add_block(w, "agent_map", c->num_modes * e, 0);
    add_mlp(w, "trajectory_decoder", 2 * c->future_steps);
    add_mlp(w, "score_decoder", 1);
    w->memory = calloc(w->total ? w->total : 1, sizeof(float));
    if (!w->memory) return -1;
    w->conv = next_dense(w, &index);
    w->lstm_kernel = at(w, &index);  /* input_weight, and recurrent_weight right after it */
    index++;
    w->lstm_bias = at(w, &index);
    w->waypoint = next_dense(w, &index);
    w->lane_attributes = next_dense(w, &index);
    w->fusion = next_dense(w, &index);
    point_block(w, &index, &w->agent_agent, 1);
    point_block(w, &index, &w->agent_map, 0);
    for (i = 0; i <= c->num_decoder_hidden; i++) w->trajectory[i] = next_dense(w, &index);
    for (i = 0; i <= c->num_decoder_hidden; i++) w->score[i] = next_dense(w, &index);
    return 0;
}

void mmtp_weights_free(mmtp_weights *w) {
    free(w->memory);
    w->memory = NULL;
}

/* ---- layers -------------------------------------------------------------------------------- */

#define TILE_ROWS 8
#define TILE_COLS 8

/* The rows [r0, r1) and columns [c0, c1) of out = inp W + b, one row at a time: for each
 * input i, the row's outputs += inp[r, i] W[i, c0:c1] (contiguous, so it vectorises). */
static void matmul_rows(float *out, const float *inp, const float *weight, const float *bias, int r0, int r1,
                        int c0, int c1, int d_in, int d_out, size_t in_stride) {
    int r, c, i;
    for (r = r0; r < r1; r++) {
        const float *x = inp + (size_t)r * in_stride;
        float *y = out + (size_t)r * d_out;
        for (c = c0; c < c1; c++) y[c] = bias ? bias[c] : 0.0f;
        for (i = 0; i < d_in; i++) {
            const float a = x[i], *w_row = weight + (size_t)i * d_out;
            for (c = c0; c < c1; c++) y[c] += a * w_row[c];
        }
    }
}

/* Dense layer: out = inp W + b.
 * inp (rows, d_in), row r at inp + r * in_stride; weight (d_in, d_out), input-major as the
 * canonical layout; bias (d_out,) or NULL; out (rows, d_out).
 * Every output is bias + sum_i inp[r, i] W[i, c] summed in the order of i, in tiles of 8 rows
 * by 8 columns held in registers (each weight read once per 8 input rows) and, at the edges,
 * row by row: the same operations in the same order, so the same bits wherever a row falls. */
static void matmul_forward(float *out, const float *inp, const float *weight, const float *bias,
                           int rows, int d_in, int d_out, size_t in_stride) {
    int r0, c0, r, c, i, full_cols = d_out - d_out % TILE_COLS;
    for (r0 = 0; r0 + TILE_ROWS <= rows; r0 += TILE_ROWS) {
        for (c0 = 0; c0 < full_cols; c0 += TILE_COLS) {
            float acc[TILE_ROWS][TILE_COLS];
            for (r = 0; r < TILE_ROWS; r++)
                for (c = 0; c < TILE_COLS; c++) acc[r][c] = bias ? bias[c0 + c] : 0.0f;
            for (i = 0; i < d_in; i++) {
                const float *w_row = weight + (size_t)i * d_out + c0;
                for (r = 0; r < TILE_ROWS; r++) {
                    const float a = inp[(size_t)(r0 + r) * in_stride + i];
                    for (c = 0; c < TILE_COLS; c++) acc[r][c] += a * w_row[c];
                }
            }
            for (r = 0; r < TILE_ROWS; r++)
                for (c = 0; c < TILE_COLS; c++) out[(size_t)(r0 + r) * d_out + c0 + c] = acc[r][c];
        }
        if (full_cols < d_out)
            matmul_rows(out, inp, weight, bias, r0, r0 + TILE_ROWS, full_cols, d_out, d_in, d_out, in_stride);
    }
    matmul_rows(out, inp, weight, bias, r0, rows, 0, d_out, d_in, d_out, in_stride);
}

/* ELU(x) = x if x > 0 else exp(x) - 1   (Clevert et al., 2016), in place over n values. */
static void elu_forward(float *x, size_t n) {
    size_t i;
    for (i = 0; i < n; i++) x[i] = x[i] > 0.0f ? x[i] : expm1f(x[i]);
}

/* sigma(x) = 1 / (1 + exp(-x)), in the two halves that never overflow. */
static float sigmoid(float x) {
    float e = expf(-fabsf(x));
    return x >= 0.0f ? 1.0f / (1.0f + e) : e / (1.0f + e);
}

/* LN(x) = gamma (x - mu) / sqrt(sigma^2 + eps) + beta over the last axis (biased variance).
 * inp, out (rows, d), may be the same; gamma, beta (d,). */
static void layernorm_forward(float *out, const float *inp, const float *gamma, const float *beta, int rows, int d,
                              float eps) {
    int r, i;
    for (r = 0; r < rows; r++) {
        const float *x = inp + (size_t)r * d;
        float *y = out + (size_t)r * d;
        float mean = 0.0f, var = 0.0f, scale;
        for (i = 0; i < d; i++) mean += x[i];
        mean /= (float)d;
        for (i = 0; i < d; i++) var += (x[i] - mean) * (x[i] - mean);
        var /= (float)d;
        scale = sqrtf(var + eps);
        for (i = 0; i < d; i++) y[i] = gamma[i] * (x[i] - mean) / scale + beta[i];
    }
}

/* Conv1d over time, valid padding, stride 1: y[t] = b + sum_{j<k} x[t + j] W[j].
 * x (sequences, T, c_in); weight (k, c_in, c_out), the canonical (Keras) layout, which is a
 * (k c_in, c_out) matrix: each output step is a dense layer over the k steps x[t .. t+k-1],
 * which lie one after the other in memory. out (sequences, T - k + 1, c_out). */
static void conv1d_forward(float *out, const float *x, dense conv, int sequences, int steps, int c_in, int c_out,
                           int k) {
    int s, out_steps = steps - k + 1;
    for (s = 0; s < sequences; s++)
        matmul_forward(out + (size_t)s * out_steps * c_out, x + (size_t)s * steps * c_in, conv.weight, conv.bias,
                       out_steps, k * c_in, c_out, (size_t)c_in);
}

/* LSTM (Hochreiter and Schmidhuber, 1997), one layer from h_0 = c_0 = 0, the last output kept:
 *     z_t = [x_t, h_{t-1}] [W; U] + b                                  (S, 4H)
 *     i = sigma(z[0:H])  f = sigma(z[H:2H])  g = tanh(z[2H:3H])  o = sigma(z[3H:4H])
 *     c_t = f c_{t-1} + i g        h_t = o tanh(c_t)
 * x (S, T, C); kernel: the canonical input_weight (C, 4H) and recurrent_weight (H, 4H), one
 * after the other, i.e. one (C + H, 4H) matrix; bias (4H,); h_last (S, H).
 * scratch: (S, C + H) + (S, 4H) + (S, H) floats. */
static void lstm_forward(float *h_last, const float *x, const float *kernel, const float *bias, int sequences,
                         int steps, int c_in, int hidden, float *scratch) {
    int t, s, j, width = c_in + hidden;
    float *concat = scratch;                                  /* (S, C + H): [x_t, h_{t-1}] */
    float *z = concat + (size_t)sequences * width;            /* (S, 4H) */
    float *cell = z + (size_t)sequences * 4 * hidden;         /* (S, H) */
    memset(concat, 0, sizeof(float) * (size_t)sequences * width);
    memset(cell, 0, sizeof(float) * (size_t)sequences * hidden);
    for (t = 0; t < steps; t++) {
        for (s = 0; s < sequences; s++)
            memcpy(concat + (size_t)s * width, x + ((size_t)s * steps + t) * c_in, sizeof(float) * c_in);
        matmul_forward(z, concat, kernel, bias, sequences, width, 4 * hidden, (size_t)width);
        for (s = 0; s < sequences; s++) {
            const float *zs = z + (size_t)s * 4 * hidden;
            float *c = cell + (size_t)s * hidden, *h = concat + (size_t)s * width + c_in;
            for (j = 0; j < hidden; j++) {
                float i_gate = sigmoid(zs[j]), f_gate = sigmoid(zs[hidden + j]);
                float g_gate = tanhf(zs[2 * hidden + j]), o_gate = sigmoid(zs[3 * hidden + j]);
                c[j] = f_gate * c[j] + i_gate * g_gate;
                h[j] = o_gate * tanhf(c[j]);
            }
        }
    }
    for (s = 0; s < sequences; s++)
        memcpy(h_last + (size_t)s * hidden, concat + (size_t)s * width + c_in, sizeof(float) * hidden);
}

/* a_i = m_i exp(s_i - s_max) / sum_j m_j exp(s_j - s_max): s_max the largest present score;
 * absent keys get exactly 0, and a query with no present key attends to nothing (all 0). */
static void masked_softmax(float *a, const float *s, const unsigned char *mask, int n) {
    float s_max = 0.0f, total = 0.0f;
    int i, any = 0;
    for (i = 0; i < n; i++)
        if (mask[i] && (!any || s[i] > s_max)) { s_max = s[i]; any = 1; }
    for (i = 0; i < n; i++) {
        a[i] = mask[i] ? expf(s[i] - s_max) : 0.0f;
        total += a[i];
    }
    for (i = 0; i < n; i++) a[i] = total > 0.0f ? a[i] / total : 0.0f;
}

/* Scaled dot-product attention of one query per head over K keys, folded (the same function
 * as projecting every key and value, Vaswani et al., 2017, Eq. 1):
 *     q_h . k_hi = ((W_K^h)^T q_h) . x_i + q_h . b_K^h
 *     head_h     = W_V^h (sum_i a_hi x_i) + (sum_i a_hi) b_V^h,   a_h = softmax_masked(q_h . k_hi / sqrt(d))
 * q (H d,) already projected, head h in [h d, (h + 1) d); keys (K, E) the unprojected keys =
 * values; mask (K,); key, value: the canonical (E, H d) projections; heads (H d,) out,
 * weights (H, K) out; scratch: 2 E + K floats. */
static void attention_forward(float *heads, float *weights, const float *q, const float *keys,
                              const unsigned char *mask, dense key, dense value, int num_keys, int embed,
                              int num_heads, int head_dim, float *scratch) {
    int h, i, e, j, width = num_heads * head_dim;
    float *folded = scratch, *pooled = scratch + embed, *scores = scratch + 2 * embed;
    const float scale = sqrtf((float)head_dim);
    for (h = 0; h < num_heads; h++) {
        const float *qh = q + h * head_dim;
        float *a = weights + (size_t)h * num_keys, offset = 0.0f, mass = 0.0f;
        for (e = 0; e < embed; e++) {  /* (W_K^h)^T q_h: (E,) */
            const float *w = key.weight + (size_t)e * width + h * head_dim;
            float acc = 0.0f;
            for (j = 0; j < head_dim; j++) acc += w[j] * qh[j];
            folded[e] = acc;
        }
        for (j = 0; j < head_dim; j++) offset += qh[j] * key.bias[h * head_dim + j];
        for (i = 0; i < num_keys; i++) {
            const float *x = keys + (size_t)i * embed;
            float acc = 0.0f;
            if (!mask[i]) { scores[i] = 0.0f; continue; }
            for (e = 0; e < embed; e++) acc += folded[e] * x[e];
            scores[i] = (acc + offset) / scale;
        }
        masked_softmax(a, scores, mask, num_keys);
        memset(pooled, 0, sizeof(float) * embed);
        for (i = 0; i < num_keys; i++) {  /* sum_i a_i x_i: (E,) */
            const float *x = keys + (size_t)i * embed;
            if (!mask[i]) continue;
            for (e = 0; e < embed; e++) pooled[e] += a[i] * x[e];
            mass += a[i];
        }
        for (j = 0; j < head_dim; j++) {  /* W_V^h pooled + mass b_V^h */
            float acc = 0.0f;
            for (e = 0; e < embed; e++) acc += pooled[e] * value.weight[(size_t)e * width + h * head_dim + j];
            heads[h * head_dim + j] = acc + mass * value.bias[h * head_dim + j];
        }
    }
}

/* The post-norm Transformer encoder block around an attention output (Vaswani et al., 2017):
 *     x = LN_1(query + attended)      y = LN_2(x + FFN(x)),   FFN(x) = ELU(x W_1 + b_1) W_2 + b_2
 * residual (rows, E): query + attended, overwritten by y; scratch: rows (E + F) floats. */
static void encoder_block_forward(float *residual, const encoder_block *block, int rows, int embed, int ffn,
                                  float eps, float *scratch) {
    float *hidden = scratch, *ffn_out = scratch + (size_t)rows * ffn;
    size_t i, n = (size_t)rows * embed;
    layernorm_forward(residual, residual, block->norm1_gamma, block->norm1_beta, rows, embed, eps);
    matmul_forward(hidden, residual, block->ffn_hidden.weight, block->ffn_hidden.bias, rows, embed, ffn,
                   (size_t)embed);
    elu_forward(hidden, (size_t)rows * ffn);
    matmul_forward(ffn_out, hidden, block->ffn_output.weight, block->ffn_output.bias, rows, ffn, embed, (size_t)ffn);
    for (i = 0; i < n; i++) residual[i] += ffn_out[i];
    layernorm_forward(residual, residual, block->norm2_gamma, block->norm2_beta, rows, embed, eps);
}

/* The mode-wise decoder, an MLP: x_{i+1} = ELU(x_i W_i + b_i) for the hidden layers, the last
 * layer linear. inp (rows, 3E); out (rows, d_out); scratch: 2 rows max(hidden) floats. */
static void mlp_forward(float *out, const float *inp, const dense *layers, const mmtp_config *c, int rows, int d_out,
                        float *scratch) {
    int i, widest = 0, d_in = 3 * c->embed_dim;
    float *a, *b;
    const float *x = inp;
    for (i = 0; i < c->num_decoder_hidden; i++) widest = c->decoder_hidden[i] > widest ? c->decoder_hidden[i] : widest;
    a = scratch;
    b = scratch + (size_t)rows * widest;
    for (i = 0; i <= c->num_decoder_hidden; i++) {
        int last = i == c->num_decoder_hidden, width = last ? d_out : c->decoder_hidden[i];
        float *y = last ? out : (i % 2 ? b : a);
        matmul_forward(y, x, layers[i].weight, layers[i].bias, rows, d_in, width, (size_t)d_in);
        if (!last) elu_forward(y, (size_t)rows * width);
        x = y;
        d_in = width;
    }
}

/* The map encoder (paper, Fig. 2, right), for every waypoint of every lane:
 *     e_lw = ELU(w_lw W_p + b_p)                  waypoint layer             (B L W, P)
 *     g_l  = max_w e_lw                           lane aggregate             (B L, P)
 *     u_l  = ELU(onehot(attr_l) W_a + b_a)        lane-attribute layer       (B L, Q)
 *     m_lw = ELU([e_lw, g_l, u_l] W_f + b_f)      fusion                     (B L W, E)
 * the fusion split as e_lw W_f[0:P] + ([g_l, u_l] W_f[P:] + b_f), the second part once per lane.
 * An attribute of -1 (unknown) is an all-zero one-hot group. */
static int map_encoder_forward(float *out, const mmtp_weights *w, const mmtp_batch *x) {
    const mmtp_config *c = &w->config;
    int p = c->waypoint_hidden, q = c->lane_attribute_hidden, e = c->embed_dim, lanes = x->B * x->L, l, j, a;
    size_t waypoints = (size_t)lanes * x->W, i;
    float *wp = malloc(sizeof(float) * (waypoints * p + (size_t)lanes * (2 * p + q + c->attribute_dim + e) + 1));
    float *gu, *onehot, *lane_part;
    if (!wp) return -1;
    gu = wp + waypoints * p;                        /* (B L, P + Q): [g_l, u_l] */
    onehot = gu + (size_t)lanes * (p + q);          /* (B L, sum C) */
    lane_part = onehot + (size_t)lanes * c->attribute_dim;  /* (B L, E) */
    matmul_forward(wp, x->lanes, w->waypoint.weight, w->waypoint.bias, (int)waypoints, c->waypoint_dim, p,
                   (size_t)c->waypoint_dim);
    elu_forward(wp, waypoints * p);
    memset(onehot, 0, sizeof(float) * (size_t)lanes * c->attribute_dim);
    for (l = 0; l < lanes; l++) {
        float *g = gu + (size_t)l * (p + q);
        int group = 0;
        for (j = 0; j < p; j++) {
            float m = wp[(size_t)l * x->W * p + j];
            for (i = 1; i < (size_t)x->W; i++) {
                float v = wp[((size_t)l * x->W + i) * p + j];
                m = v > m ? v : m;
            }
            g[j] = m;
        }
        for (a = 0; a < c->num_attributes; a++) {
            int category = x->lane_attributes[(size_t)l * c->num_attributes + a];
            if (category >= 0) onehot[(size_t)l * c->attribute_dim + group + category] = 1.0f;
            group += c->attribute_classes[a];
        }
    }
    /* u_l, written into the last Q columns of gu (row stride P + Q) */
    for (l = 0; l < lanes; l++)
        matmul_forward(gu + (size_t)l * (p + q) + p, onehot + (size_t)l * c->attribute_dim, w->lane_attributes.weight,
                       w->lane_attributes.bias, 1, c->attribute_dim, q, (size_t)c->attribute_dim);
    for (l = 0; l < lanes; l++) elu_forward(gu + (size_t)l * (p + q) + p, (size_t)q);
    matmul_forward(lane_part, gu, w->fusion.weight + (size_t)p * e, w->fusion.bias, lanes, p + q, e, (size_t)(p + q));
    matmul_forward(out, wp, w->fusion.weight, NULL, (int)waypoints, p, e, (size_t)p);
    for (i = 0; i < waypoints; i++) {
        const float *lp = lane_part + (i / x->W) * e;
        for (j = 0; j < e; j++) out[i * e + j] += lp[j];
    }
    elu_forward(out, waypoints * e);
    free(wp);
    return 0;
}

/* ---- the forward pass ---------------------------------------------------------------------- */

int mmtp_outputs_alloc(mmtp_outputs *o, const mmtp_config *c, int B, int N, int L, int W) {
    size_t m = (size_t)c->num_modes, e = (size_t)c->embed_dim, b = (size_t)B;
    memset(o, 0, sizeof *o);
    o->trajectories = malloc(sizeof(float) * (b * m * c->future_steps * 2 + 1));
    o->probabilities = malloc(sizeof(float) * (b * m + 1));
    o->scores = malloc(sizeof(float) * (b * m + 1));
    o->agent_attention = malloc(sizeof(float) * (b * c->num_heads * N + 1));
    o->map_attention = malloc(sizeof(float) * (b * m * L * W + 1));
    o->agent_features = malloc(sizeof(float) * (b * N * e + 1));
    o->waypoint_features = malloc(sizeof(float) * (b * L * W * e + 1));
    o->interaction = malloc(sizeof(float) * (b * e + 1));
    o->map_heads = malloc(sizeof(float) * (b * m * e + 1));
    o->mode_features = malloc(sizeof(float) * (b * m * e + 1));
    o->decoder_input = malloc(sizeof(float) * (b * m * 3 * e + 1));
    if (!o->trajectories || !o->probabilities || !o->scores || !o->agent_attention || !o->map_attention
        || !o->agent_features || !o->waypoint_features || !o->interaction || !o->map_heads || !o->mode_features
        || !o->decoder_input) {
        mmtp_outputs_free(o);
        return -1;
    }
    return 0;
}

void mmtp_outputs_free(mmtp_outputs *o) {
    free(o->trajectories); free(o->probabilities); free(o->scores); free(o->agent_attention);
    free(o->map_attention); free(o->agent_features); free(o->waypoint_features); free(o->interaction);
    free(o->map_heads); free(o->mode_features); free(o->decoder_input);
    memset(o, 0, sizeof *o);
}

static size_t max_size(size_t a, size_t b) { return a > b ? a : b; }

/* The model (paper, Fig. 1), as mmtp.reference.model.forward:
 *     a   = AgentEncoder(agents)                  (B, N, E)      Conv1d, ELU, LSTM
 *     m   = MapEncoder(lanes, lane_attributes)    (B, L, W, E)
 *     h   = AgentAgent(a_0; a, agents_mask)       (B, E)         multi-head attention, block
 *     z   = AgentMap(h; m, lanes_mask)            (B, M, E)      multi-modal attention, block
 *     x_m = [a_0, h, z_m]                         (B, M, 3E)
 *     Y   = TrajectoryDecoder(x)                  (B, M, T_f, 2)
 *     p   = softmax_m(ScoreDecoder(x))            (B, M) */
int mmtp_forward(const mmtp_weights *w, const mmtp_batch *x, mmtp_outputs *out) {
    const mmtp_config *c = &w->config;
    int B = x->B, N = x->N, L = x->L, W = x->W, K = L * W, b, m, i;
    int e = c->embed_dim, M = c->num_modes, H = c->num_heads, hd = c->num_heads * c->head_dim;
    int steps = c->history_steps - c->conv_kernel + 1, widest = 1;
    size_t sequences = (size_t)B * N, rows_bm = (size_t)B * M, scratch_size;
    float *scratch, *conv, *queries, *residual, *heads, *attention_scratch;
    unsigned char *key_mask;
    for (i = 0; i < c->num_decoder_hidden; i++) widest = c->decoder_hidden[i] > widest ? c->decoder_hidden[i] : widest;
    scratch_size = max_size(max_size(
        sequences * steps * c->conv_channels + sequences * ((size_t)c->conv_channels + 6 * (size_t)e),  /* conv, lstm */
        (size_t)B * (max_size(hd, (size_t)M * e) + hd) + rows_bm * e                     /* queries, heads, residual */
        + 2 * (size_t)e + max_size(N, K) + rows_bm * ((size_t)e + c->ffn_dim)),          /* attention, block */
        2 * rows_bm * widest) + 1;                                                         /* decoders */
    scratch = malloc(sizeof(float) * scratch_size);
    key_mask = malloc((size_t)K + 1);
    if (!scratch || !key_mask) { free(scratch); free(key_mask); return -1; }

    /* agent encoder: a_n = LSTM(ELU(Conv1d(s_n)))_T, one sequence per agent slot */
    conv = scratch;
    conv1d_forward(conv, x->agents, w->conv, (int)sequences, c->history_steps, c->agent_state_dim, c->conv_channels,
                   c->conv_kernel);
    elu_forward(conv, sequences * steps * c->conv_channels);
    lstm_forward(out->agent_features, conv, w->lstm_kernel, w->lstm_bias, (int)sequences, steps, c->conv_channels, e,
                 conv + sequences * steps * c->conv_channels);

    /* map encoder */
    if (map_encoder_forward(out->waypoint_features, w, x)) { free(scratch); free(key_mask); return -1; }

    /* agent-agent encoder: the target (slot 0) queries every present agent, itself included */
    queries = scratch;                                   /* (B, max(H d, M E)) */
    heads = queries + (size_t)B * (hd > M * e ? hd : M * e);  /* (B, H d) */
    residual = heads + (size_t)B * hd;                   /* (B M, E) */
    attention_scratch = residual + rows_bm * e;          /* 2 E + max(N, K), then the block's (rows (E + F)) */
    matmul_forward(queries, out->agent_features, w->agent_agent.query.weight, w->agent_agent.query.bias, B, e, hd,
                   (size_t)N * e);
    for (b = 0; b < B; b++)
        attention_forward(heads + (size_t)b * hd, out->agent_attention + (size_t)b * H * N, queries + (size_t)b * hd,
                          out->agent_features + (size_t)b * N * e, x->agents_mask + (size_t)b * N,
                          w->agent_agent.key, w->agent_agent.value, N, e, H, c->head_dim, attention_scratch);
    matmul_forward(residual, heads, w->agent_agent.output.weight, w->agent_agent.output.bias, B, hd, e, (size_t)hd);
    for (b = 0; b < B; b++)
        for (i = 0; i < e; i++) residual[(size_t)b * e + i] += out->agent_features[(size_t)b * N * e + i];
    encoder_block_forward(residual, &w->agent_agent, B, e, c->ffn_dim, c->layer_norm_eps, attention_scratch);
    memcpy(out->interaction, residual, sizeof(float) * (size_t)B * e);

    /* agent-map encoder: h queries every waypoint of the present lanes, one head per mode */
    matmul_forward(queries, out->interaction, w->agent_map.query.weight, w->agent_map.query.bias, B, e, M * e,
                   (size_t)e);
    for (b = 0; b < B; b++) {
        int l;
        for (l = 0; l < L; l++) memset(key_mask + (size_t)l * W, x->lanes_mask[(size_t)b * L + l] ? 1 : 0, (size_t)W);
        attention_forward(out->map_heads + (size_t)b * M * e, out->map_attention + (size_t)b * M * K,
                          queries + (size_t)b * M * e, out->waypoint_features + (size_t)b * K * e, key_mask,
                          w->agent_map.key, w->agent_map.value, K, e, M, e, attention_scratch);
    }
    for (b = 0; b < B; b++)
        for (m = 0; m < M; m++)
            for (i = 0; i < e; i++)
                residual[((size_t)b * M + m) * e + i] = out->interaction[(size_t)b * e + i]
                                                        + out->map_heads[((size_t)b * M + m) * e + i];
    encoder_block_forward(residual, &w->agent_map, (int)rows_bm, e, c->ffn_dim, c->layer_norm_eps, attention_scratch);
    memcpy(out->mode_features, residual, sizeof(float) * rows_bm * e);

    /* decoders: x_m = [a_0, h, z_m] */
    for (b = 0; b < B; b++)
        for (m = 0; m < M; m++) {
            float *d = out->decoder_input + ((size_t)b * M + m) * 3 * e;
            memcpy(d, out->agent_features + (size_t)b * N * e, sizeof(float) * e);
            memcpy(d + e, out->interaction + (size_t)b * e, sizeof(float) * e);
            memcpy(d + 2 * e, out->mode_features + ((size_t)b * M + m) * e, sizeof(float) * e);
        }
    mlp_forward(out->trajectories, out->decoder_input, w->trajectory, c, (int)rows_bm, 2 * c->future_steps, scratch);
    mlp_forward(out->scores, out->decoder_input, w->score, c, (int)rows_bm, 1, scratch);
    for (b = 0; b < B; b++) {  /* p = softmax over the modes */
        const float *s = out->scores + (size_t)b * M;
        float *p = out->probabilities + (size_t)b * M, s_max = s[0], total = 0.0f;
        for (m = 1; m < M; m++) s_max = s[m] > s_max ? s[m] : s_max;
        for (m = 0; m < M; m++) { p[m] = expf(s[m] - s_max); total += p[m]; }
        for (m = 0; m < M; m++) p[m] /= total;
    }
    free(scratch);
    free(key_mask);
    return 0;
}
