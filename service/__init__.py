"""meshbake's service layer: jobs, the queue, workers and storage. It calls `baker`, never `api`."""
