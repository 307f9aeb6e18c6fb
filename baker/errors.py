"""One exception hierarchy for the baker. The CLI maps it to exit code 2, the API to problem+json."""


class BakeError(Exception):
    """Base of every error that is the input's fault (a bad file, bad settings, a limit)."""

    title = "Bake error"
    status = 422

    def __init__(self, detail: str, *, field: str | None = None):
        super().__init__(detail)
        self.detail = detail
        self.field = field


class MeshError(BakeError):
    """A mesh file is missing, malformed, or lacks what the bake needs (UVs, triangles)."""

    title = "Invalid mesh"


class SettingsError(BakeError):
    """A setting is out of range or inconsistent with the others."""

    title = "Invalid settings"


class LimitError(BakeError):
    """The job would pass a configured limit (memory, triangles, map size)."""

    title = "Limit exceeded"
    status = 413


class Canceled(Exception):
    """Raised inside a bake when its cancel callback says stop. Not the input's fault."""
