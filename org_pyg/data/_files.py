"""Reading the files a user gives: their text, and errors that name them.

The readers of :mod:`org_pyg.data`, :mod:`org_pyg.eval` and the configurations use
these, so that a file that is not what it claims (another encoding, binary
garbage, a corrupt image) ends in a :class:`~org_pyg._errors.DataFileError` naming
it rather than in whatever the decoding library raises.
"""
from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Iterator, Type, Union

from .._errors import DataFileError

PathLike = Union[str, os.PathLike]


def one_line(exc: BaseException) -> str:
    """The message of ``exc`` on one line (YAML and zip errors span several)."""
    return " ".join(str(exc).split())


def read_text(path: PathLike, what: str) -> str:
    """The text of the file at ``path``, decoded as UTF-8 (a leading byte-order
    mark is dropped).

    Raises:
        DataFileError: naming the file and ``what`` it should hold, when it is not
            UTF-8 text (latin-1, UTF-16, binary data).
    """
    data = Path(path).read_bytes()
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise DataFileError(f"{path}: not UTF-8 text (byte {e.start}: {e.reason}); "
                            f"expected {what}") from None


@contextlib.contextmanager
def reading(path: PathLike, what: str, *errors: Type[BaseException]) -> Iterator[None]:
    """Turn the ``errors`` a decoding library raises inside the block into a
    :class:`DataFileError` that names ``path`` and says it is not ``what``; the
    package's own errors pass through unchanged."""
    try:
        yield
    except DataFileError:
        raise
    except errors as e:
        raise DataFileError(f"{path}: could not be read as {what} ({type(e).__name__}: "
                            f"{one_line(e)})") from e
