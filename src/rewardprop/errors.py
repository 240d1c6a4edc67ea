"""Error and warning types raised for bad or degenerate input."""

from __future__ import annotations


class InputError(ValueError):
    """Invalid input: the message names the field at fault and how to fix it."""

    def __init__(self, field: str, problem: str, fix: str) -> None:
        self.field = field
        self.problem = problem
        self.fix = fix
        super().__init__(f"{field}: {problem}. Fix: {fix}")

    def __reduce__(self) -> tuple[type[InputError], tuple[str, str, str]]:
        # the default pickles ``args`` (the one message) into a three-argument constructor,
        # so an error raised in a worker process could not reach its parent
        return (type(self), (self.field, self.problem, self.fix))


class DegenerateInputWarning(UserWarning):
    """Valid input for which the result is trivial or partly undetermined."""


class ConvergenceWarning(UserWarning):
    """An iterative step stopped before its tolerance; the result was repaired or replaced."""
