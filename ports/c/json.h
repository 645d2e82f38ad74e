/* A small JSON reader: enough for safetensors headers and the model's configuration.
 *
 * json_parse builds a tree of json_value nodes (objects keep their keys in order); every
 * string is decoded (escapes, \uXXXX with surrogate pairs) to NUL-terminated UTF-8. Depth
 * is limited, numbers are doubles (integers up to 2^53 are exact), and any error returns
 * -1 with a message naming the byte offset. C99, libc only.
 */
#ifndef MMTP_JSON_H
#define MMTP_JSON_H

#include <stddef.h>

typedef enum { JSON_NULL, JSON_BOOL, JSON_NUMBER, JSON_STRING, JSON_ARRAY, JSON_OBJECT } json_type;

typedef struct json_value {
    json_type type;
    int boolean;
    double number;
    char *string;               /* JSON_STRING: NUL-terminated UTF-8 */
    size_t length;              /* JSON_STRING: bytes; JSON_ARRAY / JSON_OBJECT: items */
    struct json_value *items;   /* JSON_ARRAY / JSON_OBJECT: the values */
    char **keys;                /* JSON_OBJECT: the keys, in order */
} json_value;

/* Parse text[0 .. length) into *out; 0 on success, -1 with err filled on failure. */
int json_parse(const char *text, size_t length, json_value *out, char *err, size_t err_size);
void json_free(json_value *value);
/* The value of `key` in an object, or NULL. */
const json_value *json_get(const json_value *object, const char *key);
/* An integer-valued number in [lo, hi] into *out; 0 on success, -1 otherwise. */
int json_integer(const json_value *value, double lo, double hi, long long *out);

#endif
