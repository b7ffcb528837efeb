"""Exceptions for bad user input.

Every error a user can cause by a case file or a mesh file is an :class:`InputError`
whose message is one paragraph that names the offending field (or file) and says what
is allowed. The CLI prints that paragraph and exits with status 2, without a traceback.
"""


class InputError(Exception):
    """Bad user input; ``str(err)`` is the one-paragraph message for the user."""


class CaseError(InputError):
    """A case file (or case dictionary) that is malformed or asks for the impossible."""


class MeshError(InputError):
    """A mesh or geometry file that cannot be used: not 2D, no triangles, degenerate."""
