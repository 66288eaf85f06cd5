"""Stand-alone export script run by ``gesturelets convert-models --yolo`` in an interpreter that
has torch and ultralytics (the ``yolo`` extra). It imports only those, numpy and the standard
library, so it can run in a separate environment, and it works offline: Ultralytics' online checks
and settings file are kept out (``YOLO_OFFLINE``, a settings folder in the work folder).

    python _yoloexport.py WEIGHTS_PT WORK_DIR OUT_ONNX FEED_NPY REFERENCE_NPY

Exports ``WEIGHTS_PT`` (a copy in ``WORK_DIR``: Ultralytics writes next to the weights) to ONNX
with a dynamic input size (opset 17, simplified), and writes the PyTorch model's output for the
input in ``FEED_NPY`` to ``REFERENCE_NPY``, so the caller can check the ONNX file against it.
"""
from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

OPSET = 17


def main(weights: str, work: str, out: str, feed: str, reference: str) -> None:
    work_dir = Path(work)
    os.environ["YOLO_OFFLINE"] = "1"
    os.environ["YOLO_CONFIG_DIR"] = str(work_dir / "ultralytics-settings")
    os.environ.setdefault("YOLO_VERBOSE", "False")
    import numpy as np
    import torch
    from ultralytics import YOLO

    pt = work_dir / Path(weights).name
    shutil.copyfile(weights, pt)
    model = YOLO(str(pt))
    if model.task != "pose":
        raise SystemExit(f"{weights}: an Ultralytics {model.task!r} model, not a pose model")
    x = np.load(feed)
    net = model.model.float().eval()
    with torch.no_grad():
        y = net(torch.from_numpy(x))
    y = y[0] if isinstance(y, (list, tuple)) else y
    np.save(reference, y.numpy())
    h, w = x.shape[2:]
    exported = model.export(format="onnx", dynamic=True, simplify=True, opset=OPSET, imgsz=(h, w), device="cpu")
    shutil.move(str(exported), out)


if __name__ == "__main__":
    if len(sys.argv) != 6:
        raise SystemExit(__doc__)
    main(*sys.argv[1:])
