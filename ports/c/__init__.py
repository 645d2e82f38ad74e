"""The C port (C99, libc and libm only): the model's forward pass as a port of the process
protocol (docs/protocol.md, docs/ports.md).

    json.c, safetensors.c     a JSON reader; the one safetensors reader and writer (weight files, frames)
    model.c                   every layer as a plain function, and the forward pass, float32
    main.c                    the protocol loop (`mmtp-c-port`), and `--info FILE.safetensors`
    Makefile                  `make` builds build/mmtp-c-port with `cc`
    build.py                  the same build from Python: `python -m mmtp.ports.c.build`

`mmtp conform --impl c` builds it (if needed) and runs the suite on it; so does
`mmtp conform --impl "exec:$(python -m mmtp.ports.c.build)"`.
"""
