"""Errors shown to users: one line, naming the file, topic or field.

Every error the CLI prints derives from :class:`DiacubeError` and renders as
``error: <where>: <field>: <message>``.
"""


class DiacubeError(Exception):
    """Base of all user-facing errors.

    Args:
        message: what is wrong, one line.
        where: the file or log the error is about (optional).
        field: the topic, field or key inside it (optional).
    """

    def __init__(self, message: str, where: str | None = None, field: str | None = None):
        self.message = message
        self.where = where
        self.field = field
        super().__init__(self.one_line())

    def one_line(self) -> str:
        parts = [p for p in (self.where, self.field) if p]
        return ": ".join([*parts, self.message])


class LogFormatError(DiacubeError):
    """A log file is unreadable, truncated, or a topic/field is missing or malformed."""


class ConfigError(DiacubeError):
    """A config file or flag is invalid (unknown key, wrong type, out of range)."""


class EstimationError(DiacubeError):
    """An estimator cannot run on the given input (for example no primary gyro)."""
