"""The one exception type that reaches users: the CLI prints its message as a single line."""


class EcogearError(Exception):
    """A user-facing error. The message names the file, field or line at fault."""
