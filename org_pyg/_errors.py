"""The error type of bad input: a file, a field or an argument a user gave. The
command line prints such an error's message, which names what was wrong, without a
traceback (:func:`org_pyg.cli.main`); any other exception is a bug and keeps it."""


class InputError(Exception):
    """Base of the package's errors about what a user gave (``ConfigError``,
    ``CheckpointError``, ``AblationError``, ``DataFileError``)."""


class DataFileError(InputError, ValueError):
    """A data file (detections, poses, splits, statistics, images, timestamps ...)
    cannot be read or holds a bad value; the message names the file, and the field
    or line where there is one. A ``ValueError`` too, as the readers raised before."""


#: What the command line reports as bad input: the package's errors, and those the
#: standard library and NumPy raise for unreadable files and bad values.
INPUT_ERRORS = (InputError, OSError, ValueError, KeyError)
