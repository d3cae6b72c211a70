"""The error types of knitfab.

Every error raised on purpose derives from :class:`KnitfabError`; the command
line turns one into a single line on stderr and exit code 1.
"""

from __future__ import annotations


class KnitfabError(Exception):
    """Root of every error knitfab raises on purpose."""


class InvalidInputError(KnitfabError, ValueError):
    """The input (a file, a mesh, an option) cannot be processed.

    The message names the file or element at fault and, where it helps, a count
    and one location, so that a user can act on it.
    """


class StageError(KnitfabError):
    """A pipeline stage failed on input it accepted.

    Parameters
    ----------
    stage : str
        Name of the stage (``"remesh"``, ...).
    message : str
        What went wrong.
    source : str, optional
        The input file the stage was working on; when given, the message
        starts with it (``"<source>: <stage>: <message>"``).
    another_seed : bool
        Another stitch mesh (another ``--seed``) may get past this stop: a
        stitch that came out crushed or folded, not a model thinner than the
        knit.
    """

    def __init__(self, stage: str, message: str, *, source: str | None = None, another_seed: bool = False):
        text = f"{stage}: {message}"
        super().__init__(f"{source}: {text}" if source else text)
        self.stage = stage
        self.detail = message
        self.source = source
        self.another_seed = another_seed

    def with_context(self, detail: str | None = None, *, source: str | None = None) -> StageError:
        """The same stop (stage, ``another_seed``) with another ``detail`` and ``source``: what a
        caller raises when it adds the input's name or a component's label."""
        return StageError(self.stage, self.detail if detail is None else detail, source=source,
                          another_seed=self.another_seed)
