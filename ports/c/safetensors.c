/* The one reader and writer of safetensors (see safetensors.h). */
#include "safetensors.h"

#include <stdlib.h>
#include <string.h>

#define ST_MAX_HEADER ((uint64_t)16 << 20)   /* a header lists a few dozen tensors: kilobytes */
#define ST_MAX_DATA ((uint64_t)8 << 30)

static const struct { const char *name; size_t size; } DTYPES[] = {
    {"F64", 8}, {"F32", 4}, {"F16", 2}, {"I64", 8}, {"I32", 4}, {"I16", 2}, {"I8", 1},
    {"U64", 8}, {"U32", 4}, {"U16", 2}, {"U8", 1}, {"BOOL", 1},
};
#define N_DTYPES (sizeof DTYPES / sizeof DTYPES[0])

const char *st_dtype_name(st_dtype dtype) { return DTYPES[dtype].name; }
size_t st_itemsize(st_dtype dtype) { return DTYPES[dtype].size; }

static int little_endian(void) {
    const uint16_t one = 1;
    return *(const unsigned char *)&one == 1;
}

static int read_exact(FILE *stream, void *buffer, size_t n) {
    return n == 0 || fread(buffer, 1, n, stream) == n;
}

void st_free(st_frame *frame) {
    json_free(&frame->header);
    free(frame->tensors);
    free(frame->data);
    memset(frame, 0, sizeof *frame);
}

static int compare_begin(const void *a, const void *b) {
    const st_tensor *x = a, *y = b;
    return x->begin < y->begin ? -1 : x->begin > y->begin ? 1 : (x->end < y->end ? -1 : x->end > y->end);
}

static int parse_tensor(const char *name, const json_value *entry, st_tensor *t, char *err, size_t err_size) {
    const json_value *dtype = json_get(entry, "dtype"), *shape = json_get(entry, "shape");
    const json_value *offsets = json_get(entry, "data_offsets");
    size_t i, bytes;
    long long v, begin, end;
    t->name = name;
    if (entry->type != JSON_OBJECT || entry->length != 3 || !dtype || !shape || !offsets) {
        snprintf(err, err_size, "tensor '%s': expected exactly \"dtype\", \"shape\" and \"data_offsets\"", name);
        return -1;
    }
    for (i = 0; i < N_DTYPES; i++)
        if (dtype->type == JSON_STRING && strcmp(dtype->string, DTYPES[i].name) == 0) break;
    if (i == N_DTYPES) { snprintf(err, err_size, "tensor '%s': unknown dtype", name); return -1; }
    t->dtype = (st_dtype)i;
    if (shape->type != JSON_ARRAY || shape->length > ST_MAX_DIMS) {
        snprintf(err, err_size, "tensor '%s': shape must be a list of at most %d integers", name, ST_MAX_DIMS);
        return -1;
    }
    t->ndim = (int)shape->length;
    t->count = 1;
    for (i = 0; i < shape->length; i++) {
        if (json_integer(&shape->items[i], 0, 4294967296.0, &v)) {
            snprintf(err, err_size, "tensor '%s': shape entries must be integers in [0, 2^32]", name);
            return -1;
        }
        t->shape[i] = v;
        if (v && t->count > (size_t)(ST_MAX_DATA / (uint64_t)v)) {
            snprintf(err, err_size, "tensor '%s': too many elements", name);
            return -1;
        }
        t->count *= (size_t)v;
    }
    if (offsets->type != JSON_ARRAY || offsets->length != 2
        || json_integer(&offsets->items[0], 0, (double)ST_MAX_DATA, &begin)
        || json_integer(&offsets->items[1], 0, (double)ST_MAX_DATA, &end) || begin > end) {
        snprintf(err, err_size, "tensor '%s': data_offsets must be [begin, end] with 0 <= begin <= end", name);
        return -1;
    }
    t->begin = (size_t)begin;
    t->end = (size_t)end;
    bytes = t->count * DTYPES[t->dtype].size;
    if (t->end - t->begin != bytes) {
        snprintf(err, err_size, "tensor '%s': its shape needs %lu bytes, data_offsets hold %lu", name,
                 (unsigned long)bytes, (unsigned long)(t->end - t->begin));
        return -1;
    }
    return 0;
}

int st_read(FILE *stream, st_frame *frame, char *err, size_t err_size) {
    unsigned char prefix[8];
    uint64_t n = 0;
    size_t i, got, position, n_tensors = 0;
    char *text;
    st_tensor *sorted;
    memset(frame, 0, sizeof *frame);
    if (!little_endian()) { snprintf(err, err_size, "this port assumes a little-endian host"); return -1; }
    got = fread(prefix, 1, 8, stream);
    if (got == 0 && feof(stream)) return 1;
    if (got != 8) { snprintf(err, err_size, "the stream ended inside a frame's length"); return -1; }
    for (i = 0; i < 8; i++) n |= (uint64_t)prefix[i] << (8 * i);
    if (n > ST_MAX_HEADER) {
        snprintf(err, err_size, "header length %llu is more than %llu bytes: not a frame", (unsigned long long)n,
                 (unsigned long long)ST_MAX_HEADER);
        return -1;
    }
    text = malloc((size_t)n + 1);
    if (!text) { snprintf(err, err_size, "out of memory"); return -1; }
    if (!read_exact(stream, text, (size_t)n)) {
        free(text);
        snprintf(err, err_size, "the stream ended inside a frame's header");
        return -1;
    }
    text[n] = '\0';
    if (json_parse(text, (size_t)n, &frame->header, err, err_size)) { free(text); return -1; }
    free(text);
    if (frame->header.type != JSON_OBJECT) { snprintf(err, err_size, "the header is not a JSON object"); goto fail; }
    frame->tensors = calloc(frame->header.length ? frame->header.length : 1, sizeof *frame->tensors);
    if (!frame->tensors) { snprintf(err, err_size, "out of memory"); goto fail; }
    for (i = 0; i < frame->header.length; i++) {
        const char *key = frame->header.keys[i];
        const json_value *entry = &frame->header.items[i];
        size_t j;
        for (j = 0; j < i; j++)
            if (strcmp(frame->header.keys[j], key) == 0) {
                snprintf(err, err_size, "duplicate key '%s' in the header", key);
                goto fail;
            }
        if (strcmp(key, "__metadata__") == 0) {
            if (entry->type != JSON_OBJECT) { snprintf(err, err_size, "__metadata__ must be an object"); goto fail; }
            for (j = 0; j < entry->length; j++)
                if (entry->items[j].type != JSON_STRING) {
                    snprintf(err, err_size, "__metadata__['%s'] must be a string", entry->keys[j]);
                    goto fail;
                }
            frame->metadata = entry;
            continue;
        }
        if (parse_tensor(key, entry, &frame->tensors[n_tensors], err, err_size)) goto fail;
        n_tensors++;
    }
    frame->count = n_tensors;
    /* the byte ranges must tile [0, D) without gap or overlap */
    sorted = malloc((n_tensors ? n_tensors : 1) * sizeof *sorted);
    if (!sorted) { snprintf(err, err_size, "out of memory"); goto fail; }
    memcpy(sorted, frame->tensors, n_tensors * sizeof *sorted);
    qsort(sorted, n_tensors, sizeof *sorted, compare_begin);
    for (i = 0, position = 0; i < n_tensors; i++) {
        if (sorted[i].begin != position) {
            snprintf(err, err_size, "tensor '%s' starts at byte %lu, expected %lu (ranges must not leave a gap or "
                     "overlap)", sorted[i].name, (unsigned long)sorted[i].begin, (unsigned long)position);
            free(sorted);
            goto fail;
        }
        position = sorted[i].end;
    }
    free(sorted);
    frame->data_length = position;
    frame->data = malloc(position ? position : 1);
    if (!frame->data) { snprintf(err, err_size, "out of memory for %lu bytes of data", (unsigned long)position); goto fail; }
    if (!read_exact(stream, frame->data, position)) {
        snprintf(err, err_size, "the stream ended inside a frame's data");
        goto fail;
    }
    for (i = 0; i < n_tensors; i++) {
        const st_tensor *t = &frame->tensors[i];
        size_t j;
        if (t->dtype != ST_BOOL) continue;
        for (j = t->begin; j < t->end; j++)
            if (frame->data[j] > 1) {
                snprintf(err, err_size, "BOOL tensor '%s' holds the byte %d", t->name, frame->data[j]);
                goto fail;
            }
    }
    return 0;
fail:
    st_free(frame);
    return -1;
}

const char *st_meta(const st_frame *frame, const char *key) {
    const json_value *v = frame->metadata ? json_get(frame->metadata, key) : NULL;
    return v ? v->string : NULL;
}

const st_tensor *st_find(const st_frame *frame, const char *name) {
    size_t i;
    for (i = 0; i < frame->count; i++)
        if (strcmp(frame->tensors[i].name, name) == 0) return &frame->tensors[i];
    return NULL;
}

/* memcpy: the data of a tensor need not be aligned */
#define LOAD(type) do { type x; memcpy(&x, p, sizeof x); return x; } while (0)

double st_get_double(const st_frame *frame, const st_tensor *t, size_t i) {
    const unsigned char *p = frame->data + t->begin + i * DTYPES[t->dtype].size;
    switch (t->dtype) {
        case ST_F64: LOAD(double);
        case ST_F32: LOAD(float);
        case ST_I64: LOAD(int64_t);
        case ST_I32: LOAD(int32_t);
        case ST_I16: LOAD(int16_t);
        case ST_I8: LOAD(int8_t);
        case ST_U64: LOAD(uint64_t);
        case ST_U32: LOAD(uint32_t);
        case ST_U16: LOAD(uint16_t);
        case ST_U8: case ST_BOOL: return *p;
        default: return 0.0;  /* F16: not read by this port */
    }
}

long long st_get_integer(const st_frame *frame, const st_tensor *t, size_t i) {
    const unsigned char *p = frame->data + t->begin + i * DTYPES[t->dtype].size;
    switch (t->dtype) {
        case ST_I64: LOAD(int64_t);
        case ST_I32: LOAD(int32_t);
        case ST_I16: LOAD(int16_t);
        case ST_I8: LOAD(int8_t);
        case ST_U32: LOAD(uint32_t);
        case ST_U16: LOAD(uint16_t);
        case ST_U8: case ST_BOOL: return *p;
        default: return 0;
    }
}

/* ---- writing ----------------------------------------------------------------------------- */

typedef struct { char *text; size_t length, capacity; int failed; } buffer;

static void put(buffer *b, const char *s, size_t n) {
    if (b->failed) return;
    if (b->length + n + 1 > b->capacity) {
        size_t grown = b->capacity ? b->capacity : 256;
        char *text;
        while (grown < b->length + n + 1) grown *= 2;
        text = realloc(b->text, grown);
        if (!text) { b->failed = 1; return; }
        b->text = text;
        b->capacity = grown;
    }
    memcpy(b->text + b->length, s, n);
    b->length += n;
    b->text[b->length] = '\0';
}

static void put_str(buffer *b, const char *s) { put(b, s, strlen(s)); }

static void put_json_string(buffer *b, const char *s) {
    char escape[8];
    put(b, "\"", 1);
    for (; *s; s++) {
        unsigned char c = (unsigned char)*s;
        if (c == '"' || c == '\\') { escape[0] = '\\'; escape[1] = (char)c; put(b, escape, 2); }
        else if (c < 0x20) { snprintf(escape, sizeof escape, "\\u%04x", c); put_str(b, escape); }
        else put(b, (const char *)&c, 1);
    }
    put(b, "\"", 1);
}

int st_write(FILE *stream, const char *const *metadata, size_t n_meta, const st_output *tensors, size_t n_tensors) {
    buffer b = {NULL, 0, 0, 0};
    size_t i, offset = 0;
    unsigned char prefix[8];
    char number[64];
    int d;
    put_str(&b, "{\"__metadata__\":{");
    for (i = 0; i < n_meta; i++) {
        if (i) put_str(&b, ",");
        put_json_string(&b, metadata[2 * i]);
        put_str(&b, ":");
        put_json_string(&b, metadata[2 * i + 1]);
    }
    put_str(&b, "}");
    for (i = 0; i < n_tensors; i++) {
        size_t count = 1, bytes;
        for (d = 0; d < tensors[i].ndim; d++) count *= (size_t)tensors[i].shape[d];
        bytes = count * DTYPES[tensors[i].dtype].size;
        put_str(&b, ",");
        put_json_string(&b, tensors[i].name);
        put_str(&b, ":{\"dtype\":\"");
        put_str(&b, DTYPES[tensors[i].dtype].name);
        put_str(&b, "\",\"shape\":[");
        for (d = 0; d < tensors[i].ndim; d++) {
            snprintf(number, sizeof number, d ? ",%lld" : "%lld", (long long)tensors[i].shape[d]);
            put_str(&b, number);
        }
        snprintf(number, sizeof number, "],\"data_offsets\":[%lu,%lu]}", (unsigned long)offset,
                 (unsigned long)(offset + bytes));
        put_str(&b, number);
        offset += bytes;
    }
    put_str(&b, "}");
    while (!b.failed && b.length % 8) put_str(&b, " ");  /* the data starts 8-byte aligned */
    if (b.failed) { free(b.text); return -1; }
    for (i = 0; i < 8; i++) prefix[i] = (unsigned char)(((uint64_t)b.length >> (8 * i)) & 0xFF);
    if (fwrite(prefix, 1, 8, stream) != 8 || fwrite(b.text, 1, b.length, stream) != b.length) { free(b.text); return -1; }
    free(b.text);
    for (i = 0; i < n_tensors; i++) {
        size_t count = 1, bytes;
        for (d = 0; d < tensors[i].ndim; d++) count *= (size_t)tensors[i].shape[d];
        bytes = count * DTYPES[tensors[i].dtype].size;
        if (bytes && fwrite(tensors[i].data, 1, bytes, stream) != bytes) return -1;
    }
    return fflush(stream) == 0 ? 0 : -1;
}
