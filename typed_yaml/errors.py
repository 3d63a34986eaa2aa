"""The two ways a typed YAML file can be wrong: the user's file, or our schema."""

from __future__ import annotations

__all__ = ["SchemaDefinitionError", "SchemaError", "one_line"]


def one_line(text: str) -> str:
    """``text`` with every control character escaped, so a message is always exactly one line.

    Keys, values and file names come from the user's file: a quoted key may hold a newline.
    """
    if text.isprintable():
        return text
    return "".join(ch if ch.isprintable() else repr(ch)[1:-1] for ch in text)


class SchemaError(ValueError):
    """A YAML file (or mapping) does not match its schema: the user's input is wrong.

    ``str(err)`` is the one line a user sees: ``FILE: KEY: expected X, found Y`` (``KEY`` is
    left out when the whole file is wrong, e.g. too large or not a regular file).
    """

    def __init__(self, source: str, key: str, expected: str, found: str) -> None:
        self.source = source
        self.key = key
        self.expected = expected
        self.found = found
        where = f"{source}: {key}" if key else source
        super().__init__(one_line(f"{where}: expected {expected}, found {found}"))


class SchemaDefinitionError(TypeError):
    """A dataclass declares a constraint the loader cannot honour (a misspelled ``"ge"``, bounds
    on a string, a default outside its own bounds): a bug in our code, never the user's file,
    so it is raised the first time the class is loaded, whatever the file says."""
