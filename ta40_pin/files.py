"""Writing files whole: a file through a temporary file and a rename
(:func:`write_text_atomic`), and the directories made for a write taken away again should it
fail (:func:`parents_made_for`). The viewer's scene HTML and every output of the commands
(:mod:`identification.outputs`) are written through them."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = ["parents_made_for", "write_text_atomic"]


@contextlib.contextmanager
def parents_made_for(path: Path) -> Iterator[None]:
    """Make the missing directories above ``path``; should the block fail (an error, an
    interrupt), remove again those of them still empty, deepest first: a write that did
    not happen leaves no directory behind."""
    missing = [parent for parent in path.parents if not parent.exists()]  # deepest first
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        yield
    except BaseException:
        for parent in missing:
            try:
                parent.rmdir()
            except OSError:  # something else is in it now: it stays, and so do those above
                break
        raise


def write_text_atomic(path: Path | str, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary file beside it and a rename.

    Readers see the old file or the new one, never half of it; a failure removes the
    temporary file, and the directories made for it (:func:`parents_made_for`). The result
    has ordinary permissions (0644).
    """
    path = Path(path)
    with parents_made_for(path):
        tmp = ""
        try:  # the temporary file made inside: an interrupt just after it still removes it
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text)
            os.chmod(tmp, 0o644)
            os.replace(tmp, path)
        finally:
            if tmp and os.path.exists(tmp):
                os.unlink(tmp)
    return path
