"""The REST API: trials as a service, supervision, e-stop and exports (FastAPI)."""

from server.api.app import Settings, create_app

__all__ = ["Settings", "create_app"]
