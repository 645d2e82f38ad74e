# The C port: C99, the C standard library and libm only.
#     make            build ./build/mmtp-c-port
#     make clean
# `python -m mmtp.ports.c.build` builds the same binary with the same flags (what the tests
# and `--impl c` use); CC and CFLAGS may be overridden here as there.
CC ?= cc
CFLAGS ?= -std=c99 -O2 -Wall -Wextra -pedantic
SOURCES = json.c safetensors.c model.c main.c
HEADERS = json.h safetensors.h model.h

build/mmtp-c-port: $(SOURCES) $(HEADERS)
	mkdir -p build
	$(CC) $(CFLAGS) -o $@ $(SOURCES) -lm

clean:
	rm -rf build

.PHONY: clean
