"""User-facing errors: one line that names the offending field and the fix."""


class PdircolError(Exception):
    """Base class of every error pdircol reports to a user without a traceback."""

    exit_code = 2


class TaskError(PdircolError):
    """Bad input: a task-file field is malformed, unknown or inconsistent.

    ``field`` is the dotted TOML key (``phases.nodes``); the message says what to change.
    """

    def __init__(self, field: str, message: str):
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")


class SolverError(PdircolError):
    """The NLP solver did not converge (the best iterate is still written)."""

    exit_code = 1
