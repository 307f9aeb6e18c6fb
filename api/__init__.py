"""meshbake's HTTP layer: FastAPI routers and the dashboard. It calls `service`."""
