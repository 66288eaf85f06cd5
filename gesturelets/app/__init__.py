"""The gesturelets service (FastAPI, REST + WebSocket) and the ``gesturelets`` command line."""
