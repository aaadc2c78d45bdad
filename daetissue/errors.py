"""Errors that daetissue reports to its users.

Every error carries a one-line message that names what is wrong (file, key, value,
node, bar, time).  The command line prints exactly that line; nothing else.
"""


class DaetissueError(Exception):
    """Base class: a problem the user can act on, described in one line."""


class SceneError(DaetissueError):
    """A scene file (or scene dictionary) is refused before anything runs."""

    def __init__(self, source, key, problem):
        self.source = str(source)
        self.key = key
        self.problem = problem
        where = f"{self.source}: " if source else ""
        # a key that is empty or holds a newline or control character (a scene may
        # have any string as a key) is quoted, so that the message stays one line
        what = ("" if key is None else f"{key}: " if key and key.isprintable()
                else f"{key!r}: ")
        super().__init__(f"{where}{what}{problem}")


class SolverError(DaetissueError):
    """A run stopped: the integrator failed, or the state left the model's domain."""

    def __init__(self, message, t=None):
        self.t = t
        super().__init__(message)
