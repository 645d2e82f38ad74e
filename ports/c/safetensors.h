/* The one reader (and writer) of safetensors, for weight files and protocol frames alike.
 *
 * A safetensors file, and every message of the process protocol (docs/protocol.md), is
 *
 *     8 bytes   N, the header's length, unsigned little-endian
 *     N bytes   a JSON object: {name: {"dtype", "shape", "data_offsets": [begin, end]}, ...,
 *               "__metadata__": {string: string}}
 *     D bytes   the tensors' data, little-endian, C order; D = the largest end offset
 *
 * st_read reads one from a stream and checks every rule (known dtype, sizes that match the
 * shapes, byte ranges that tile the data without gap or overlap, BOOL bytes 0 or 1).
 * st_write writes one. C99, libc only; assumes a little-endian host (checked at run time).
 */
#ifndef MMTP_SAFETENSORS_H
#define MMTP_SAFETENSORS_H

#include <stddef.h>
#include <stdint.h>
#include <stdio.h>

#include "json.h"

#define ST_MAX_DIMS 16

typedef enum { ST_F64, ST_F32, ST_F16, ST_I64, ST_I32, ST_I16, ST_I8, ST_U64, ST_U32, ST_U16, ST_U8, ST_BOOL } st_dtype;

typedef struct {
    const char *name;       /* points into the parsed header */
    st_dtype dtype;
    int ndim;
    int64_t shape[ST_MAX_DIMS];
    size_t count;           /* elements */
    size_t begin, end;      /* byte range in the data */
} st_tensor;

typedef struct {
    json_value header;
    const json_value *metadata;   /* "__metadata__", or NULL */
    st_tensor *tensors;
    size_t count;
    unsigned char *data;
    size_t data_length;
} st_frame;

/* 0: a frame was read; 1: the stream ended cleanly before its first byte; -1: an error (err says what). */
int st_read(FILE *stream, st_frame *frame, char *err, size_t err_size);
void st_free(st_frame *frame);
const char *st_dtype_name(st_dtype dtype);
size_t st_itemsize(st_dtype dtype);
/* A metadata string, or NULL. */
const char *st_meta(const st_frame *frame, const char *key);
/* A tensor by name, or NULL. */
const st_tensor *st_find(const st_frame *frame, const char *name);
/* Element i of a tensor as a double (any numeric dtype but F16) / as a 64-bit integer (integer dtypes and BOOL). */
double st_get_double(const st_frame *frame, const st_tensor *tensor, size_t i);
long long st_get_integer(const st_frame *frame, const st_tensor *tensor, size_t i);

/* What st_write writes: a tensor's name, dtype, shape and bytes. */
typedef struct {
    const char *name;
    st_dtype dtype;
    int ndim;
    int64_t shape[ST_MAX_DIMS];
    const void *data;
} st_output;

/* Write one frame: metadata as key, value pairs (2 * n_meta strings), then the tensors; 0 or -1. */
int st_write(FILE *stream, const char *const *metadata, size_t n_meta, const st_output *tensors, size_t n_tensors);

#endif
