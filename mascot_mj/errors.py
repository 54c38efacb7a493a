"""User-facing errors: one line naming the field and the fix, never a traceback."""


class MascotError(Exception):
    """A mistake in the user's input (scenario, directory, option).

    The CLI prints ``str(error)`` on one line and exits with status 2.
    """


class ScenarioError(MascotError, ValueError):
    """A scenario field is missing, malformed or inconsistent.

    Parameters
    ----------
    field : str
        Dotted path of the offending field, e.g. ``"terminal.shape.weights"``.
    problem : str
        What is wrong and how to fix it.
    """

    def __init__(self, field: str, problem: str):
        self.field = field
        self.problem = problem
        super().__init__(f"{field}: {problem}" if field else problem)


class OptionError(MascotError, ValueError):
    """An option (command line or API keyword) is out of range; the message names it, the
    value and the range accepted."""
