"""owrt's HTTP service: a thin FastAPI app that queues scene and radio-map jobs for worker processes."""
