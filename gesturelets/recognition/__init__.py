"""Skeletons to gestures: gesturelet descriptors, the codebook, the bag-of-gesturelets recogniser,
its tuning and online detector, the default model's recipe, dataset loaders, the synthetic
generator and Ward metrics.

Never imports onnxruntime, OpenCV or FastAPI. Submodules are imported on demand.
"""
