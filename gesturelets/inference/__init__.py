"""Frames to skeletons: pose models on ONNX Runtime, frame sources, fish-eye undistortion and the
multi-person tracker. Submodules are imported on demand."""
