"""Readers and writers for the files the toolkit meets. Imports nothing else of ours.

Every reader raises :class:`InputError` with a message that names the file and the problem,
so a batch run can record it and keep going.
"""


class InputError(ValueError):
    """A user file is missing, malformed or inconsistent. ``str(err)`` names the file."""

    def __init__(self, path, problem):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


__all__ = ["InputError"]
