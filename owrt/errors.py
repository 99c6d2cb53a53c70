"""One root error; each subclass also inherits the matching built-in."""


class OwrtError(Exception):
    """Root of every error owrt raises on purpose."""


class InvalidSpecError(OwrtError, ValueError):
    """An argument is out of range or of an unknown value; ``field`` names it."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field


class SourceUnavailableError(OwrtError, ConnectionError):
    """A data source cannot be reached; ``retryable`` says whether trying again may help."""

    def __init__(self, source: str, message: str, retryable: bool = False):
        super().__init__(f"{source}: {message}")
        self.source = source
        self.retryable = retryable


class SourceDataError(OwrtError, ValueError):
    """A source was read but its content is unusable (corrupt, wrong format, no coverage)."""

    def __init__(self, source: str, message: str):
        super().__init__(f"{source}: {message}")
        self.source = source


class GeometryError(OwrtError, RuntimeError):
    """Geometry could not be built from otherwise valid inputs."""


class SolverError(OwrtError, RuntimeError):
    """The renderer or radio solver failed or was configured inconsistently."""


# One table for the edges: an error's CLI exit code, its HTTP status in the service, and its label.
OUTCOMES: dict[type, tuple[int, int, str]] = {
    InvalidSpecError: (2, 422, "invalid input"),
    SourceDataError: (3, 422, "source problem"),
    SourceUnavailableError: (3, 503, "source problem"),
    OwrtError: (1, 422, "error"),
}


def outcome(exc: OwrtError) -> tuple[int, int, str]:
    """(exit code, HTTP status, label) of ``exc``: the entry of its nearest class in OUTCOMES."""
    return next(OUTCOMES[cls] for cls in type(exc).__mro__ if cls in OUTCOMES)


class OwrtWarning(UserWarning):
    """A result that is computed but needs the user's attention (too few rays, data caveats)."""
