"""Sphinx directive `vibro-columns`: a table of columns from a {name: description} dict in the
code, so the reference pages say what the code says.

    ```{vibro-columns} incore.experiment.recorder:COLUMN_DOC
    ```
"""
import importlib

from docutils import nodes
from sphinx.util.docutils import SphinxDirective


class ColumnsDirective(SphinxDirective):
    required_arguments = 1
    has_content = False

    def run(self):
        modname, _, attr = self.arguments[0].partition(":")
        doc = getattr(importlib.import_module(modname), attr)
        table = nodes.table(classes=["vibro-columns"])
        group = nodes.tgroup(cols=2)
        table += group
        group += nodes.colspec(colwidth=1)
        group += nodes.colspec(colwidth=4)
        head = nodes.thead()
        group += head
        row = nodes.row()
        for title in ("column", "meaning (unit first where it has one)"):
            row += nodes.entry("", nodes.paragraph(text=title))
        head += row
        body = nodes.tbody()
        group += body
        for name, text in doc.items():
            row = nodes.row()
            row += nodes.entry("", nodes.paragraph("", "", nodes.literal(text=name)))
            row += nodes.entry("", nodes.paragraph(text=str(text)))
            body += row
        self.env.note_dependency(importlib.import_module(modname).__file__)
        return [table]


def setup(app):
    app.add_directive("vibro-columns", ColumnsDirective)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
