"""Error types for user input: each message names the file, the key or variable and the value."""


class InputError(ValueError):
    """Bad user-supplied input (scenario, map, stream, CSV).

    The CLI turns it into a one-line message and exit status 2, without a traceback.

    Parameters
    ----------
    source : str
        The file (or other source) the bad input came from.
    key : str
        The key, variable or column at fault.
    message : str
        What is wrong and what is expected.
    """

    def __init__(self, source, key, message):
        self.source = str(source)
        self.key = str(key)
        super().__init__(f"{self.source}: {self.key}: {message}")


class ScenarioError(InputError):
    """A scenario TOML file is invalid."""


class MapError(InputError):
    """A gravity map grid is invalid or unreadable."""


class StreamError(InputError):
    """A stream or solution file is invalid, truncated or unreadable."""
