"""One router per resource of the REST API and the WebSockets; ``ROUTERS`` is what the app includes."""
from gesturelets.app.routers import (clips, datasets, evaluations, events, health, jobs, labels, models, sources,
                                     stream, training)

ROUTERS = (health.router, clips.router, labels.router, datasets.router, jobs.router, training.router,
           evaluations.router, models.router, events.router, stream.router, sources.router)
