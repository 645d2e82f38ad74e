/* The multi-modal Transformer motion predictor (Huang, Mo, Lv, ICRA 2022) in C99, float32.
 *
 * One configuration (mmtp_config, read from the contract's Config JSON), one block of
 * canonical weights (mmtp_weights: the names and input-major layouts of mmtp.spec.weights),
 * and the forward pass over a batch (mmtp_forward): every layer is a plain function in
 * model.c, in the manner of llm.c's train_gpt2.c. Axes as in mmtp.spec.schema: B batch,
 * N agents (slot 0 the target), T_h history steps, S agent state, L lanes, W waypoints,
 * D waypoint width, A lane attributes, H heads, M modes, T_f future steps, E feature width.
 */
#ifndef MMTP_MODEL_H
#define MMTP_MODEL_H

#include <stddef.h>

#include "json.h"

#define MMTP_MAX_ATTRIBUTES 16
#define MMTP_MAX_HIDDEN 16
#define MMTP_MAX_PARAMETERS (64 + 4 * MMTP_MAX_HIDDEN)

typedef struct {
    int history_steps, future_steps, num_modes, agent_state_dim, waypoint_dim;
    int num_attributes, attribute_classes[MMTP_MAX_ATTRIBUTES], attribute_dim;
    int embed_dim, ffn_dim, num_heads, head_dim, conv_channels, conv_kernel;
    int waypoint_hidden, lane_attribute_hidden;
    int num_decoder_hidden, decoder_hidden[MMTP_MAX_HIDDEN];
    float layer_norm_eps;
} mmtp_config;

/* Read the fields the model needs from a Config JSON object; 0, or -1 with err naming the field. */
int mmtp_config_from_json(const json_value *json, mmtp_config *config, char *err, size_t err_size);

/* One canonical parameter: its name and shape (as mmtp.spec.weights.parameter_shapes lists them). */
typedef struct {
    char name[64];
    int ndim;
    int shape[3];
    size_t count;
    size_t offset;   /* into mmtp_weights.memory */
} mmtp_parameter;

typedef struct { const float *weight, *bias; } dense;

typedef struct {
    dense query, key, value, output;   /* output: the agent-agent encoder only */
    const float *norm1_gamma, *norm1_beta, *norm2_gamma, *norm2_beta;
    dense ffn_hidden, ffn_output;
} encoder_block;

typedef struct {
    mmtp_config config;
    mmtp_parameter parameters[MMTP_MAX_PARAMETERS];
    int num_parameters;
    size_t total;             /* floats */
    float *memory;            /* every parameter, in canonical order */
    /* pointers into memory, by layer */
    dense conv;               /* (k, S, C), (C,) */
    const float *lstm_kernel; /* input_weight (C, 4E) then recurrent_weight (E, 4E): one (C + E, 4E) matrix */
    const float *lstm_bias;   /* (4E,) */
    dense waypoint, lane_attributes, fusion;
    encoder_block agent_agent, agent_map;
    dense trajectory[MMTP_MAX_HIDDEN + 1], score[MMTP_MAX_HIDDEN + 1];
} mmtp_weights;

/* Lay out the canonical parameters of a configuration and allocate them (uninitialised); 0 or -1. */
int mmtp_weights_init(mmtp_weights *w, const mmtp_config *config);
void mmtp_weights_free(mmtp_weights *w);

/* A batch, already validated: padded slots zeroed (attributes -1), float32. */
typedef struct {
    int B, N, L, W;
    const float *agents;              /* (B, N, T_h, S) */
    const unsigned char *agents_mask; /* (B, N) */
    const float *lanes;               /* (B, L, W, D) */
    const int *lane_attributes;       /* (B, L, A) */
    const unsigned char *lanes_mask;  /* (B, L) */
} mmtp_batch;

/* Every output and named intermediate of the forward pass (mmtp.spec.schema's names). */
typedef struct {
    float *trajectories;      /* (B, M, T_f, 2) */
    float *probabilities;     /* (B, M) */
    float *scores;            /* (B, M) */
    float *agent_attention;   /* (B, H, N) */
    float *map_attention;     /* (B, M, L, W) */
    float *agent_features;    /* (B, N, E) */
    float *waypoint_features; /* (B, L, W, E) */
    float *interaction;       /* (B, E) */
    float *map_heads;         /* (B, M, E) */
    float *mode_features;     /* (B, M, E) */
    float *decoder_input;     /* (B, M, 3E) */
} mmtp_outputs;

/* Allocate the outputs for a batch's sizes; 0 or -1 (out of memory). */
int mmtp_outputs_alloc(mmtp_outputs *out, const mmtp_config *c, int B, int N, int L, int W);
void mmtp_outputs_free(mmtp_outputs *out);
/* The forward pass (inference, dropout off); 0, or -1 when out of memory. */
int mmtp_forward(const mmtp_weights *w, const mmtp_batch *batch, mmtp_outputs *out);

#endif
