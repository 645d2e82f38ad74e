"""Benchmarks of the implementations, the suite and the data pipeline (`mmtp bench`).

    cli        `mmtp bench`: the plan of parts, one subprocess each, the table and --json
    parts      the measured parts, one function each (`python -m mmtp.benchmarks.parts NAME OPTIONS`)
    timing     median and spread after warm-up, thread limits (threadpoolctl), peak memory
    flops      FLOPs per sample counted from the layer shapes, per formulation
    report     ratios, achieved rates, the issue's targets (met/missed, by how much), the table

`results-cpu.json` is the committed output of a full run on the project's 2-core CPU machine.
`encode_throughput.py` is the scene-encoding script (stage by stage); `mmtp bench` times
the encoding end to end.
"""
