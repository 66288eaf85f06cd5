"""Stand-alone conversion script run by ``gesturelets convert-models`` in an interpreter that has
``tensorflow-cpu==2.21.0`` and ``tf2onnx==1.17.0`` (the ``convert`` extra). It imports only those,
numpy and the standard library, so it can run in a separate environment.

    python _tfconvert.py tfjs MODEL_JSON OUT_ONNX
    python _tfconvert.py graphdef GRAPH_PB OUT_ONNX INPUT:0 OUTPUT:0
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

OPSET = "17"
FUSED_OPS = ("_FusedConv2D", "FusedDepthwiseConv2dNative", "_FusedMatMul")


def _numpy_shim() -> None:
    # tf2onnx 1.17 still calls np.product, which NumPy 2 removed.
    import numpy as np

    if not hasattr(np, "product"):
        np.product = np.prod  # type: ignore[attr-defined]


def fix_tfjs_json(src: Path, dst: Path) -> int:
    """Fill attributes that TF 2.21 requires but the old tfjs JSON lacks; returns how many were added.

    ``TArgs`` of the fused ops (the types of the extra fused inputs) and every attribute with a
    default in TF's op registry (e.g. ``TopKV2.index_type``).
    """
    from google.protobuf import json_format
    from tensorflow.python.framework import op_def_registry

    data = json.loads(src.read_text())
    added = 0
    graphs = [data["modelTopology"]]
    graphs += data["modelTopology"].get("library", {}).get("function", [])
    for graph in graphs:
        for node in graph.get("node", graph.get("nodeDef", [])):
            attr = node.setdefault("attr", {})
            op = node.get("op", "")
            if op in FUSED_OPS and "TArgs" not in attr:
                n_args = len([i for i in node.get("input", []) if not i.startswith("^")]) - 2
                dtype = attr.get("T", {}).get("type", "DT_FLOAT")
                attr["TArgs"] = {"list": {"type": [dtype] * max(n_args, 0)}}
                attr.setdefault("num_args", {"i": str(max(n_args, 0))})
                added += 1
            op_def = op_def_registry.get(op)
            if op_def is None:
                continue
            for a in op_def.attr:
                if a.name not in attr and a.HasField("default_value"):
                    attr[a.name] = json_format.MessageToDict(a.default_value)
                    added += 1
    dst.write_text(json.dumps(data))
    return added


def _tf2onnx(argv: list[str]) -> None:
    import runpy

    _numpy_shim()
    sys.argv = ["tf2onnx.convert", *argv]
    try:
        runpy.run_module("tf2onnx.convert", run_name="__main__")
    except SystemExit as e:
        if e.code not in (0, None):
            raise


def main(argv: list[str]) -> int:
    kind = argv[0]
    if kind == "tfjs":
        src, out = Path(argv[1]), Path(argv[2])
        fixed = src.with_name(src.stem + ".fixed.json")
        n = fix_tfjs_json(src, fixed)
        print(f"filled {n} attributes in {src.name}", flush=True)
        _tf2onnx(["--tfjs", str(fixed), "--output", str(out), "--opset", OPSET])
    elif kind == "graphdef":
        src, out, inp, outp = Path(argv[1]), Path(argv[2]), argv[3], argv[4]
        _tf2onnx(["--graphdef", str(src), "--inputs", inp, "--outputs", outp, "--output", str(out),
                  "--opset", OPSET])
    else:
        raise SystemExit(f"unknown kind {kind!r}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
