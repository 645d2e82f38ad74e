/* A small JSON reader (see json.h). */
#include "json.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define JSON_MAX_DEPTH 64

typedef struct {
    const char *text;
    size_t length, at;
    char *err;
    size_t err_size;
} parser;

static int fail(parser *p, const char *what) {
    if (p->err && p->err_size)
        snprintf(p->err, p->err_size, "JSON: %s at byte %lu", what, (unsigned long)p->at);
    return -1;
}

static void skip_space(parser *p) {
    while (p->at < p->length) {
        char c = p->text[p->at];
        if (c != ' ' && c != '\t' && c != '\n' && c != '\r') break;
        p->at++;
    }
}

static int literal(parser *p, const char *word) {
    size_t n = strlen(word);
    if (p->length - p->at < n || memcmp(p->text + p->at, word, n) != 0) return fail(p, "unexpected token");
    p->at += n;
    return 0;
}

static int hex4(parser *p, unsigned *out) {
    unsigned v = 0;
    int i;
    if (p->length - p->at < 4) return fail(p, "short \\u escape");
    for (i = 0; i < 4; i++) {
        char c = p->text[p->at++];
        v <<= 4;
        if (c >= '0' && c <= '9') v |= (unsigned)(c - '0');
        else if (c >= 'a' && c <= 'f') v |= (unsigned)(c - 'a' + 10);
        else if (c >= 'A' && c <= 'F') v |= (unsigned)(c - 'A' + 10);
        else return fail(p, "bad \\u escape");
    }
    *out = v;
    return 0;
}

static size_t put_utf8(char *dst, unsigned cp) {
    if (cp < 0x80) { dst[0] = (char)cp; return 1; }
    if (cp < 0x800) { dst[0] = (char)(0xC0 | (cp >> 6)); dst[1] = (char)(0x80 | (cp & 0x3F)); return 2; }
    if (cp < 0x10000) {
        dst[0] = (char)(0xE0 | (cp >> 12)); dst[1] = (char)(0x80 | ((cp >> 6) & 0x3F));
        dst[2] = (char)(0x80 | (cp & 0x3F)); return 3;
    }
    dst[0] = (char)(0xF0 | (cp >> 18)); dst[1] = (char)(0x80 | ((cp >> 12) & 0x3F));
    dst[2] = (char)(0x80 | ((cp >> 6) & 0x3F)); dst[3] = (char)(0x80 | (cp & 0x3F));
    return 4;
}

/* A string starting at the opening quote; the decoded bytes are never longer than the source. */
static int parse_string(parser *p, char **out, size_t *out_length) {
    size_t start = ++p->at, n = 0;
    char *buffer;
    while (p->at < p->length && p->text[p->at] != '"') {
        if (p->text[p->at] == '\\') p->at++;
        p->at++;
    }
    if (p->at >= p->length) return fail(p, "unterminated string");
    buffer = malloc(p->at - start + 1);
    if (!buffer) return fail(p, "out of memory");
    p->at = start;
    while (p->text[p->at] != '"') {
        unsigned char c = (unsigned char)p->text[p->at++];
        if (c < 0x20) { free(buffer); return fail(p, "control character in a string"); }
        if (c != '\\') { buffer[n++] = (char)c; continue; }
        c = (unsigned char)p->text[p->at++];
        switch (c) {
            case '"': buffer[n++] = '"'; break;
            case '\\': buffer[n++] = '\\'; break;
            case '/': buffer[n++] = '/'; break;
            case 'b': buffer[n++] = '\b'; break;
            case 'f': buffer[n++] = '\f'; break;
            case 'n': buffer[n++] = '\n'; break;
            case 'r': buffer[n++] = '\r'; break;
            case 't': buffer[n++] = '\t'; break;
            case 'u': {
                unsigned cp, low;
                if (hex4(p, &cp)) { free(buffer); return -1; }
                if (cp >= 0xD800 && cp < 0xDC00) {  /* a surrogate pair */
                    if (p->length - p->at < 6 || p->text[p->at] != '\\' || p->text[p->at + 1] != 'u') {
                        free(buffer); return fail(p, "lone surrogate");
                    }
                    p->at += 2;
                    if (hex4(p, &low) || low < 0xDC00 || low >= 0xE000) { free(buffer); return fail(p, "bad surrogate"); }
                    cp = 0x10000 + ((cp - 0xD800) << 10) + (low - 0xDC00);
                } else if (cp >= 0xDC00 && cp < 0xE000) {
                    free(buffer); return fail(p, "lone surrogate");
                }
                n += put_utf8(buffer + n, cp);
                break;
            }
            default: free(buffer); return fail(p, "bad escape");
        }
    }
    p->at++;  /* the closing quote */
    buffer[n] = '\0';
    *out = buffer;
    *out_length = n;
    return 0;
}

static int parse_value(parser *p, json_value *v, int depth);

static int append(json_value *v, size_t *capacity, char *key) {
    if (v->length == *capacity) {
        size_t grown = *capacity ? 2 * *capacity : 8;
        json_value *items = realloc(v->items, grown * sizeof *items);
        if (!items) return -1;
        v->items = items;
        if (v->type == JSON_OBJECT) {
            char **keys = realloc(v->keys, grown * sizeof *keys);
            if (!keys) return -1;
            v->keys = keys;
        }
        *capacity = grown;
    }
    memset(&v->items[v->length], 0, sizeof v->items[0]);
    if (v->type == JSON_OBJECT) v->keys[v->length] = key;
    v->length++;
    return 0;
}

static int parse_container(parser *p, json_value *v, int depth) {
    char close = p->text[p->at] == '{' ? '}' : ']';
    size_t capacity = 0;
    v->type = close == '}' ? JSON_OBJECT : JSON_ARRAY;
    p->at++;
    skip_space(p);
    if (p->at < p->length && p->text[p->at] == close) { p->at++; return 0; }
    for (;;) {
        char *key = NULL;
        size_t key_length;
        skip_space(p);
        if (v->type == JSON_OBJECT) {
            if (p->at >= p->length || p->text[p->at] != '"') return fail(p, "expected a key");
            if (parse_string(p, &key, &key_length)) return -1;
            skip_space(p);
            if (p->at >= p->length || p->text[p->at] != ':') { free(key); return fail(p, "expected ':'"); }
            p->at++;
        }
        if (append(v, &capacity, key)) { free(key); return fail(p, "out of memory"); }
        if (parse_value(p, &v->items[v->length - 1], depth + 1)) return -1;
        skip_space(p);
        if (p->at >= p->length) return fail(p, "unterminated container");
        if (p->text[p->at] == ',') { p->at++; continue; }
        if (p->text[p->at] == close) { p->at++; return 0; }
        return fail(p, "expected ',' or a closing bracket");
    }
}

static int parse_number(parser *p, json_value *v) {
    size_t start = p->at;
    char buffer[64], *end;
    if (p->text[p->at] == '-') p->at++;
    if (p->at >= p->length || p->text[p->at] < '0' || p->text[p->at] > '9') return fail(p, "bad number");
    while (p->at < p->length) {
        char c = p->text[p->at];
        if ((c >= '0' && c <= '9') || c == '.' || c == 'e' || c == 'E' || c == '+' || c == '-') p->at++;
        else break;
    }
    if (p->at - start >= sizeof buffer) return fail(p, "number too long");
    memcpy(buffer, p->text + start, p->at - start);
    buffer[p->at - start] = '\0';
    v->type = JSON_NUMBER;
    v->number = strtod(buffer, &end);
    if (*end != '\0') return fail(p, "bad number");
    return 0;
}

static int parse_value(parser *p, json_value *v, int depth) {
    if (depth > JSON_MAX_DEPTH) return fail(p, "nested too deeply");
    skip_space(p);
    if (p->at >= p->length) return fail(p, "unexpected end");
    switch (p->text[p->at]) {
        case '{': case '[': return parse_container(p, v, depth);
        case '"': v->type = JSON_STRING; return parse_string(p, &v->string, &v->length);
        case 't': v->type = JSON_BOOL; v->boolean = 1; return literal(p, "true");
        case 'f': v->type = JSON_BOOL; v->boolean = 0; return literal(p, "false");
        case 'n': v->type = JSON_NULL; return literal(p, "null");
        default: return parse_number(p, v);
    }
}

int json_parse(const char *text, size_t length, json_value *out, char *err, size_t err_size) {
    parser p;
    p.text = text; p.length = length; p.at = 0; p.err = err; p.err_size = err_size;
    memset(out, 0, sizeof *out);
    if (parse_value(&p, out, 0)) { json_free(out); return -1; }
    skip_space(&p);
    if (p.at != p.length) { json_free(out); return fail(&p, "trailing characters"); }
    return 0;
}

void json_free(json_value *v) {
    size_t i;
    if (!v) return;
    if (v->type == JSON_ARRAY || v->type == JSON_OBJECT) {
        for (i = 0; i < v->length; i++) {
            json_free(&v->items[i]);
            if (v->keys) free(v->keys[i]);
        }
        free(v->items);
        free(v->keys);
    }
    if (v->type == JSON_STRING) free(v->string);
    memset(v, 0, sizeof *v);
}

const json_value *json_get(const json_value *object, const char *key) {
    size_t i;
    if (!object || object->type != JSON_OBJECT) return NULL;
    for (i = 0; i < object->length; i++)
        if (strcmp(object->keys[i], key) == 0) return &object->items[i];
    return NULL;
}

int json_integer(const json_value *value, double lo, double hi, long long *out) {
    if (!value || value->type != JSON_NUMBER) return -1;
    if (!(value->number >= lo && value->number <= hi) || floor(value->number) != value->number) return -1;
    *out = (long long)value->number;
    return 0;
}
