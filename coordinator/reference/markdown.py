"""What every generated page is made of: table cells, tables, and the docstrings a class gives its fields.

Core objects: ``cell(text)`` (text as one Markdown table cell), ``table(header,
rows)`` and ``attribute_docs(cls)`` (the string under each field of a class,
read from its source, as the loader's sections and the conditions' rows are
written).
"""

import ast
import inspect
import textwrap


def cell(text) -> str:
    """Text (a docstring's or a help's) as one table cell: on one line, its code spans in single backticks, its
    |, <, > and * kept literal."""
    parts = " ".join(str(text).split()).replace("``", "`").split("`")
    for k in range(0, len(parts), 2):  # outside the code spans
        for raw, escaped in (("<", "&lt;"), (">", "&gt;"), ("*", "\\*")):
            parts[k] = parts[k].replace(raw, escaped)
    return "`".join(parts).replace("|", "\\|")


def table(header: tuple[str, ...], rows: list[tuple]) -> list[str]:
    """A Markdown table; the cells are taken as they are (format them with cell() first)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines


def attribute_docs(cls) -> dict[str, str]:
    """Field name -> the string literal right under its annotation in the class body."""
    body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
    docs = {}
    for node, after in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant) and isinstance(after.value.value, str)):
            docs[node.target.id] = " ".join(after.value.value.split())
    return docs
