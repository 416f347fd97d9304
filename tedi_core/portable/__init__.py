"""The model in a game engine: the x0 estimate as an ONNX graph, with a JSON sidecar holding
everything else a port needs, and a reference rolling sampler in numpy and ONNX Runtime that
an engine port copies (docs/in-engine.md).

    export.py   the graph and the sidecar, from a checkpoint (torch; `tedi-export onnx`)
    sampler.py  the reference sampler: reads only the exported folder, imports no torch
    pose.py     emitted features -> local quaternions and the root position, imports no torch
"""
