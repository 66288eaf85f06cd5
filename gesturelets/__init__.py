"""gesturelets: people's skeletons, track ids and online gesture events from camera frames.

Layers, in the order data flows through them (each imports only those before it):
``skeletons`` (joint sets and the skeleton-sequence file; numpy only) → ``inference`` (frames to
tracked skeletons) → ``recognition`` (skeletons to gestures) → ``app`` (the service and the CLI).
"""
