"""mkdocs hook: the docstrings' Sphinx roles (``:class:`~soro_spt.Arm```) as code.

mkdocstrings renders docstrings as Markdown, where a role stays as the literal
text ``:class:`` before the code span; this drops the role and, for a ``~`` target,
keeps the last component of the name, as Sphinx shows it.
"""

import re

_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|attr|mod|data|obj|exc|const):<code>(~?)([^<]*)</code>")


def _short(m):
    name = m.group(2)
    if m.group(1):
        name = name.rsplit(".", 1)[-1]
    return f"<code>{name}</code>"


def on_page_content(html, **kwargs):
    return _ROLE.sub(_short, html)
