/* mmtp-c-port: the C port of the model as a port of the process protocol (docs/protocol.md).
 *
 *     mmtp-c-port                     serve requests on stdin, replies on stdout, until the end of
 *                                     stdin or a "shutdown" request (what `mmtp conform --impl exec:...` runs)
 *     mmtp-c-port --info FILE         read canonical weights from a safetensors file (the vector set's
 *                                     weights/main.safetensors), print their configuration and size
 *     mmtp-c-port --version
 *
 * Capabilities: forward, attention, intermediates (float32). A request it does not serve
 * (loss, metrics, gradients) gets status "not_supported". Errors in a request's content get
 * status "error" with a message naming the tensor and the index; bytes on stdin that are no
 * frame end the process with exit status 2, since nothing after them can be trusted.
 * Diagnostics go to stderr only: stdout carries frames and nothing else.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "json.h"
#include "model.h"
#include "safetensors.h"

#define PROTOCOL "mmtp-process/1"
#define PORT_VERSION "0.1.0"
#define WORKING_RANGE 1e15  /* mmtp.spec.batch.WORKING_RANGE["float32"]: |coordinates| a float32 model keeps finite */

#ifdef __VERSION__
#define COMPILER __VERSION__
#else
#define COMPILER "unknown compiler"
#endif

typedef struct {
    int have_config, have_weights;
    mmtp_config config;
    mmtp_weights weights;
} port_state;

static char message[1024];  /* the error of the request being served */

static int reply(const char *request, const char *id, const char *status, const char *const *extra, size_t n_extra,
                 const st_output *tensors, size_t n_tensors) {
    const char *meta[2 * 16];
    size_t n = 0, i;
    meta[2 * n] = "reply"; meta[2 * n++ + 1] = request;
    meta[2 * n] = "id"; meta[2 * n++ + 1] = id ? id : "";
    meta[2 * n] = "status"; meta[2 * n++ + 1] = status;
    for (i = 0; i < n_extra && n < 16; i++, n++) {
        meta[2 * n] = extra[2 * i];
        meta[2 * n + 1] = extra[2 * i + 1];
    }
    return st_write(stdout, meta, n, tensors, n_tensors);
}

static int reply_error(const char *request, const char *id, const char *error_type, const char *text) {
    const char *extra[] = {"error_type", error_type, "message", text};
    return reply(request, id, "error", extra, 2, NULL, 0);
}

/* ---- hello ------------------------------------------------------------------------------- */

static int config_from_string(const char *text, mmtp_config *config) {
    json_value json;
    int rc;
    if (!text) { snprintf(message, sizeof message, "hello: no \"config\""); return -1; }
    if (json_parse(text, strlen(text), &json, message, sizeof message)) return -1;
    rc = mmtp_config_from_json(&json, config, message, sizeof message);
    json_free(&json);
    return rc;
}

static int hello(port_state *state, const st_frame *request, const char *id) {
    const char *protocol = st_meta(request, "protocol");
    mmtp_config config;
    const char *extra[] = {
        "protocol", PROTOCOL,
        "name", "mmtp C port (ports/c), float32",
        "version", "mmtp-c-port " PORT_VERSION ", C99, " COMPILER,
        "dtype", "float32",
        "capabilities", "forward attention intermediates",
    };
    if (!protocol || strcmp(protocol, PROTOCOL) != 0) {
        snprintf(message, sizeof message, "hello: protocol '%s': this port speaks '%s'", protocol ? protocol : "",
                 PROTOCOL);
        return reply_error("hello", id, "ValueError", message);
    }
    if (config_from_string(st_meta(request, "config"), &config)) return reply_error("hello", id, "ValueError", message);
    if (state->have_weights) mmtp_weights_free(&state->weights);
    state->have_weights = 0;
    state->config = config;
    state->have_config = 1;
    return reply("hello", id, "ok", extra, 5, NULL, 0);
}

/* ---- weights ----------------------------------------------------------------------------- */

/* The canonical weights of `frame` (F64 or F32, every name of the configuration with its shape,
 * nothing else, finite in float32) into *w; 0, or -1 with `message` saying what is wrong. */
static int read_weights(const st_frame *frame, const mmtp_config *config, mmtp_weights *w) {
    int i, d;
    size_t j, k;
    if (mmtp_weights_init(w, config)) { snprintf(message, sizeof message, "out of memory for the weights"); return -1; }
    for (i = 0; i < w->num_parameters; i++) {
        const mmtp_parameter *p = &w->parameters[i];
        const st_tensor *t = st_find(frame, p->name);
        float *dst = w->memory + p->offset;
        if (!t) { snprintf(message, sizeof message, "weights: missing '%s'", p->name); goto fail; }
        if (t->dtype != ST_F64 && t->dtype != ST_F32) {
            snprintf(message, sizeof message, "weights: '%s' has dtype %s, expected F64 or F32", p->name,
                     st_dtype_name(t->dtype));
            goto fail;
        }
        if (t->ndim != p->ndim) goto wrong_shape;
        for (d = 0; d < p->ndim; d++)
            if (t->shape[d] != p->shape[d]) goto wrong_shape;
        for (j = 0; j < p->count; j++) {
            dst[j] = (float)st_get_double(frame, t, j);
            if (!isfinite(dst[j])) {
                snprintf(message, sizeof message, "weights: '%s' element %lu is not finite in float32 (%g)", p->name,
                         (unsigned long)j, st_get_double(frame, t, j));
                goto fail;
            }
        }
        continue;
    wrong_shape: {
            char got[256], want[64];
            size_t at_got = 0, at_want = 0;
            for (d = 0; d < t->ndim && at_got < sizeof got - 32; d++)
                at_got += (size_t)sprintf(got + at_got, d ? ", %lld" : "%lld", (long long)t->shape[d]);
            got[at_got] = '\0';
            for (d = 0; d < p->ndim; d++) at_want += (size_t)sprintf(want + at_want, d ? ", %d" : "%d", p->shape[d]);
            want[at_want] = '\0';
            snprintf(message, sizeof message, "weights: '%s' has shape (%s), expected (%s)", p->name, got, want);
            goto fail;
        }
    }
    for (k = 0; k < frame->count; k++) {
        int known = 0;
        for (i = 0; i < w->num_parameters && !known; i++) known = strcmp(frame->tensors[k].name, w->parameters[i].name) == 0;
        if (!known) {
            snprintf(message, sizeof message, "weights: unexpected tensor '%s' (not a parameter of this configuration)",
                     frame->tensors[k].name);
            goto fail;
        }
    }
    return 0;
fail:
    mmtp_weights_free(w);
    return -1;
}

static int load_weights(port_state *state, const st_frame *request, const char *id) {
    mmtp_weights w;
    if (!state->have_config) return reply_error("load_weights", id, "ValueError", "load_weights before hello");
    if (read_weights(request, &state->config, &w)) return reply_error("load_weights", id, "ValueError", message);
    if (state->have_weights) mmtp_weights_free(&state->weights);
    state->weights = w;
    state->have_weights = 1;
    return reply("load_weights", id, "ok", NULL, 0, NULL, 0);
}

/* ---- forward ----------------------------------------------------------------------------- */

typedef struct {
    mmtp_batch batch;
    float *agents, *lanes;
    int *attributes;
    unsigned char *agents_mask, *lanes_mask;
} batch_buffers;

static void free_batch(batch_buffers *x) {
    free(x->agents); free(x->lanes); free(x->attributes); free(x->agents_mask); free(x->lanes_mask);
    memset(x, 0, sizeof *x);
}

static const st_tensor *input(const st_frame *f, const char *name, int ndim, int kind) {
    const st_tensor *t = st_find(f, name);
    int ok;
    if (!t) { snprintf(message, sizeof message, "batch: missing '%s'", name); return NULL; }
    ok = kind == 'f' ? (t->dtype == ST_F64 || t->dtype == ST_F32)
       : kind == 'i' ? (t->dtype == ST_I64 || t->dtype == ST_I32) : t->dtype == ST_BOOL;
    if (!ok) {
        snprintf(message, sizeof message, "batch['%s']: dtype %s, expected %s", name, st_dtype_name(t->dtype),
                 kind == 'f' ? "F64 or F32" : kind == 'i' ? "I64 or I32" : "BOOL");
        return NULL;
    }
    if (t->ndim != ndim) {
        snprintf(message, sizeof message, "batch['%s']: %d dimensions, expected %d", name, t->ndim, ndim);
        return NULL;
    }
    return t;
}

/* A present slot's values into float32: finite, and within the working range. */
static int present_values(const st_frame *f, const st_tensor *t, const char *name, size_t slot, size_t per_slot,
                          float *dst) {
    size_t j;
    for (j = 0; j < per_slot; j++) {
        double v = st_get_double(f, t, slot * per_slot + j);
        dst[slot * per_slot + j] = (float)v;
        if (!isfinite(dst[slot * per_slot + j])) {
            snprintf(message, sizeof message, "batch['%s']: non-finite value in a present slot (or one that float32 "
                     "cannot hold) at flat index %lu", name, (unsigned long)(slot * per_slot + j));
            return -1;
        }
        if (fabs(v) > WORKING_RANGE) {
            snprintf(message, sizeof message, "batch['%s']: value %.3g at flat index %lu is beyond the working range "
                     "of a float32 model (|x| <= %g m, past which its layer norms overflow)", name, v,
                     (unsigned long)(slot * per_slot + j), WORKING_RANGE);
            return -1;
        }
    }
    return 0;
}

/* The batch of a forward request, checked as mmtp.spec.batch.validate_batch checks it: shapes,
 * dtypes, the target present, present slots finite and in range, attributes in [-1, classes - 1].
 * Padded slots may hold anything: they become zeros (attributes -1) before any layer sees them. */
static int read_batch(const st_frame *f, const mmtp_config *c, batch_buffers *x) {
    const st_tensor *agents, *agents_mask, *lanes, *attributes, *lanes_mask;
    size_t B, N, L, W, b, n, l, per_agent, per_lane, a;
    memset(x, 0, sizeof *x);
    if (!(agents = input(f, "agents", 4, 'f')) || !(agents_mask = input(f, "agents_mask", 2, 'b'))
        || !(lanes = input(f, "lanes", 4, 'f')) || !(attributes = input(f, "lane_attributes", 3, 'i'))
        || !(lanes_mask = input(f, "lanes_mask", 2, 'b')))
        return -1;
    B = (size_t)agents->shape[0]; N = (size_t)agents->shape[1];
    L = (size_t)lanes->shape[1]; W = (size_t)lanes->shape[2];
    if (agents->shape[2] != c->history_steps || agents->shape[3] != c->agent_state_dim
        || (size_t)lanes->shape[0] != B || lanes->shape[3] != c->waypoint_dim
        || (size_t)agents_mask->shape[0] != B || (size_t)agents_mask->shape[1] != N
        || (size_t)attributes->shape[0] != B || (size_t)attributes->shape[1] != L
        || attributes->shape[2] != c->num_attributes
        || (size_t)lanes_mask->shape[0] != B || (size_t)lanes_mask->shape[1] != L) {
        snprintf(message, sizeof message, "batch: shapes do not fit (B, N, T_h = %d, S = %d), (B, N), (B, L, W, D = %d), "
                 "(B, L, A = %d), (B, L)", c->history_steps, c->agent_state_dim, c->waypoint_dim, c->num_attributes);
        return -1;
    }
    if (B < 1 || N < 1 || W < 1 || B > (1 << 20) || N > (1 << 20) || L > (1 << 20) || W > (1 << 20)) {
        snprintf(message, sizeof message, "batch: expected 1 <= B, N, W and L >= 0 (each at most 2^20), got B = %lu, "
                 "N = %lu, L = %lu, W = %lu", (unsigned long)B, (unsigned long)N, (unsigned long)L, (unsigned long)W);
        return -1;
    }
    per_agent = (size_t)c->history_steps * c->agent_state_dim;
    per_lane = W * c->waypoint_dim;
    x->agents = calloc(B * N * per_agent + 1, sizeof(float));
    x->lanes = calloc(B * L * per_lane + 1, sizeof(float));
    x->attributes = malloc((B * L * c->num_attributes + 1) * sizeof(int));
    x->agents_mask = malloc(B * N + 1);
    x->lanes_mask = malloc(B * L + 1);
    if (!x->agents || !x->lanes || !x->attributes || !x->agents_mask || !x->lanes_mask) {
        snprintf(message, sizeof message, "out of memory for the batch");
        free_batch(x);
        return -1;
    }
    for (b = 0; b < B; b++) {
        if (!st_get_integer(f, agents_mask, b * N)) {
            snprintf(message, sizeof message, "batch['agents_mask']: slot 0 is the target and must be present; absent "
                     "in sample %lu", (unsigned long)b);
            free_batch(x);
            return -1;
        }
    }
    for (n = 0; n < B * N; n++) {
        x->agents_mask[n] = (unsigned char)st_get_integer(f, agents_mask, n);
        if (x->agents_mask[n] && present_values(f, agents, "agents", n, per_agent, x->agents)) { free_batch(x); return -1; }
    }
    for (l = 0; l < B * L; l++) {
        x->lanes_mask[l] = (unsigned char)st_get_integer(f, lanes_mask, l);
        if (x->lanes_mask[l] && present_values(f, lanes, "lanes", l, per_lane, x->lanes)) { free_batch(x); return -1; }
        for (a = 0; a < (size_t)c->num_attributes; a++) {
            long long v = x->lanes_mask[l] ? st_get_integer(f, attributes, l * c->num_attributes + a) : -1;
            if (v < -1 || v >= c->attribute_classes[a]) {
                snprintf(message, sizeof message, "batch['lane_attributes']: value %lld at [lane %lu, attribute %lu] "
                         "is outside [-1, %d]", v, (unsigned long)l, (unsigned long)a, c->attribute_classes[a] - 1);
                free_batch(x);
                return -1;
            }
            x->attributes[l * c->num_attributes + a] = (int)v;
        }
    }
    x->batch.B = (int)B; x->batch.N = (int)N; x->batch.L = (int)L; x->batch.W = (int)W;
    x->batch.agents = x->agents; x->batch.agents_mask = x->agents_mask; x->batch.lanes = x->lanes;
    x->batch.lane_attributes = x->attributes; x->batch.lanes_mask = x->lanes_mask;
    return 0;
}

static int wanted(const char *outputs, const char *name) {
    size_t n = strlen(name);
    const char *p = outputs;
    if (!outputs) return 1;
    while ((p = strstr(p, name)) != NULL) {
        if ((p == outputs || p[-1] == ' ') && (p[n] == '\0' || p[n] == ' ')) return 1;
        p += n;
    }
    return 0;
}

static void shape(st_output *o, const char *name, float *data, int ndim, int d0, int d1, int d2, int d3) {
    o->name = name; o->dtype = ST_F32; o->ndim = ndim; o->data = data;
    o->shape[0] = d0; o->shape[1] = d1; o->shape[2] = d2; o->shape[3] = d3;
}

static int forward(port_state *state, const st_frame *request, const char *id) {
    const mmtp_config *c = &state->config;
    const char *outputs = st_meta(request, "outputs");
    batch_buffers x;
    mmtp_outputs out;
    st_output all[11], chosen[11];
    size_t n = 0, i;
    int B, N, L, W, M = c->num_modes, E = c->embed_dim, rc;
    char seconds[32];
    const char *extra[2];
    clock_t start;
    if (!state->have_weights) return reply_error("forward", id, "RuntimeError", "forward before load_weights");
    if (read_batch(request, c, &x)) return reply_error("forward", id, "ValueError", message);
    B = x.batch.B; N = x.batch.N; L = x.batch.L; W = x.batch.W;
    if (mmtp_outputs_alloc(&out, c, B, N, L, W)) {
        free_batch(&x);
        return reply_error("forward", id, "MemoryError", "out of memory for the outputs");
    }
    start = clock();
    if (mmtp_forward(&state->weights, &x.batch, &out)) {
        free_batch(&x);
        mmtp_outputs_free(&out);
        return reply_error("forward", id, "MemoryError", "out of memory in the forward pass");
    }
    snprintf(seconds, sizeof seconds, "%.6f", (double)(clock() - start) / CLOCKS_PER_SEC);
    shape(&all[0], "trajectories", out.trajectories, 4, B, M, c->future_steps, 2);
    shape(&all[1], "probabilities", out.probabilities, 2, B, M, 0, 0);
    shape(&all[2], "scores", out.scores, 2, B, M, 0, 0);
    shape(&all[3], "agent_attention", out.agent_attention, 3, B, c->num_heads, N, 0);
    shape(&all[4], "map_attention", out.map_attention, 4, B, M, L, W);
    shape(&all[5], "agent_features", out.agent_features, 3, B, N, E, 0);
    shape(&all[6], "waypoint_features", out.waypoint_features, 4, B, L, W, E);
    shape(&all[7], "interaction", out.interaction, 2, B, E, 0, 0);
    shape(&all[8], "map_heads", out.map_heads, 3, B, M, E, 0);
    shape(&all[9], "mode_features", out.mode_features, 3, B, M, E, 0);
    shape(&all[10], "decoder_input", out.decoder_input, 3, B, M, 3 * E, 0);
    for (i = 0; i < 11; i++)
        if (wanted(outputs, all[i].name)) chosen[n++] = all[i];
    extra[0] = "cpu_seconds";
    extra[1] = seconds;
    rc = reply("forward", id, "ok", extra, 1, chosen, n);
    free_batch(&x);
    mmtp_outputs_free(&out);
    return rc;
}

/* ---- the loop ---------------------------------------------------------------------------- */

static int serve(void) {
    port_state state;
    memset(&state, 0, sizeof state);
    setvbuf(stdout, NULL, _IOFBF, 1 << 16);
    for (;;) {
        st_frame request;
        const char *kind, *id;
        int rc = st_read(stdin, &request, message, sizeof message), status;
        if (rc == 1) break;  /* the end of stdin: the client is done */
        if (rc) {
            fprintf(stderr, "mmtp-c-port: the request is not a frame: %s\n", message);
            return 2;
        }
        kind = st_meta(&request, "request");
        id = st_meta(&request, "id");
        if (!kind) kind = "";
        if (strcmp(kind, "hello") == 0) status = hello(&state, &request, id);
        else if (strcmp(kind, "load_weights") == 0) status = load_weights(&state, &request, id);
        else if (strcmp(kind, "forward") == 0) status = forward(&state, &request, id);
        else if (strcmp(kind, "shutdown") == 0) {
            reply("shutdown", id, "ok", NULL, 0, NULL, 0);
            st_free(&request);
            break;
        } else if (!strcmp(kind, "loss") || !strcmp(kind, "metrics") || !strcmp(kind, "loss_gradients")
                   || !strcmp(kind, "model_gradients") || !strcmp(kind, "parameter_gradients")) {
            const char *extra[] = {"message", "the C port computes the forward pass only"};
            status = reply(kind, id, "not_supported", extra, 1, NULL, 0);
        } else {
            snprintf(message, sizeof message, "unknown request '%s'", kind);
            status = reply_error(kind, id, "ValueError", message);
        }
        st_free(&request);
        if (status) {
            fprintf(stderr, "mmtp-c-port: cannot write the reply to stdout\n");
            return 2;
        }
    }
    if (state.have_weights) mmtp_weights_free(&state.weights);
    return 0;
}

/* --info FILE: the configuration in the file's metadata, and its weights read and checked. */
static int info(const char *path) {
    FILE *file = fopen(path, "rb");
    st_frame frame;
    mmtp_config config;
    mmtp_weights w;
    int rc;
    if (!file) { fprintf(stderr, "mmtp-c-port: cannot open '%s'\n", path); return 2; }
    rc = st_read(file, &frame, message, sizeof message);
    fclose(file);
    if (rc) { fprintf(stderr, "mmtp-c-port: '%s': %s\n", path, rc == 1 ? "empty" : message); return 2; }
    if (config_from_string(st_meta(&frame, "config"), &config) || read_weights(&frame, &config, &w)) {
        fprintf(stderr, "mmtp-c-port: '%s': %s\n", path, message);
        st_free(&frame);
        return 2;
    }
    printf("%s: format %s, %d parameter tensors, %lu parameters; E = %d, H = %d, M = %d, T_h = %d, T_f = %d\n", path,
           st_meta(&frame, "format") ? st_meta(&frame, "format") : "?", w.num_parameters, (unsigned long)w.total,
           config.embed_dim, config.num_heads, config.num_modes, config.history_steps, config.future_steps);
    mmtp_weights_free(&w);
    st_free(&frame);
    return 0;
}

int main(int argc, char **argv) {
    if (argc == 1) return serve();
    if (argc == 2 && strcmp(argv[1], "--version") == 0) {
        printf("mmtp-c-port %s (protocol %s, %s)\n", PORT_VERSION, PROTOCOL, COMPILER);
        return 0;
    }
    if (argc == 3 && strcmp(argv[1], "--info") == 0) return info(argv[2]);
    fprintf(stderr, "usage: %s              serve the process protocol on stdin / stdout\n"
                    "       %s --info FILE  read canonical weights from a safetensors file\n"
                    "       %s --version\n", argv[0], argv[0], argv[0]);
    return 2;
}
