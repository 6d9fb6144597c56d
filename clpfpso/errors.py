"""Error types whose messages are meant for users: the CLI prints them without a traceback.

Every user-facing error derives from :class:`ClpfpsoError`, and says which file and which field is wrong.
"""
from __future__ import annotations


class ClpfpsoError(Exception):
    """Base of every error clpfpso raises for bad input or an unusable setup."""


class InputError(ClpfpsoError, ValueError):
    """Bad user input: a file, field or argument that is missing, malformed or inconsistent."""

    def __init__(self, message: str, path=None, field: str | None = None):
        self.path, self.field = path, field
        where = []
        if path is not None:
            where.append(str(path))
        if field:
            where.append(f"field '{field}'")
        super().__init__((": ".join([", ".join(where), message])) if where else message)


def read_text(path, what: str = "file", error: type = InputError, encoding: str = "utf-8") -> str:
    """Text of ``path``; a missing or unreadable file raises ``error`` naming it ("<what> not found",
    "cannot read <what>: ...") instead of an OSError from deep inside."""
    from pathlib import Path
    p = Path(path)
    try:
        return p.read_text(encoding=encoding, errors="strict")
    except FileNotFoundError:
        raise error(f"{what} not found", path=p) from None
    except (OSError, UnicodeDecodeError) as e:
        raise error(f"cannot read {what}: {e}", path=p) from None


def parse_json(text: str, path=None, error: type = InputError):
    """``json.loads(text)``; malformed JSON raises ``error`` naming ``path`` and the line, and so do inputs json
    refuses with other exceptions (a number of more than 4300 digits, nesting deeper than Python's stack)."""
    import json
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise error(f"not valid JSON: {e.msg} at line {e.lineno} column {e.colno}", path=path) from None
    except (ValueError, RecursionError) as e:
        raise error(f"not usable JSON: {str(e).splitlines()[0][:120] if str(e) else type(e).__name__}",
                    path=path) from None
