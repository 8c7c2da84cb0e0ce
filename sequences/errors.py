"""Errors a user can fix: bad files, bad values. The CLI turns them into one line and exit code 2."""


class SequenceError(ValueError):
    """A sequence or trajectory file cannot be read as asked; the message names the file/line/value."""
