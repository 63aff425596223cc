"""MkDocs hook: the Sphinx roles of the docstrings become cross-references.

The docstrings name objects Sphinx-style (``:class:`~rxspike.errors.RuleError```), which
mkdocstrings renders as text (``:class:<code>~rxspike.errors.RuleError</code>``). This hook
turns each into an optional cross-reference of mkdocs-autorefs: a link where the reference
renders the target, plain code where it does not (a private name, a method named without its
class). On a reference page a name that does not start with ``rxspike`` is looked up in the
page's subpackage (``simulate`` on ``reference/sim.md`` is ``rxspike.sim.simulate``). A ``~``
target shows only the last part of its dotted name, as Sphinx does.
"""

from __future__ import annotations

import html
import re
from typing import Any

_ROLE = re.compile(r":(?:class|func|meth|attr|mod|data|exc|obj|const):<code>(~?)([^<]+)</code>")
_PEP = re.compile(r":pep:<code>(\d+)</code>")


def _reference(match: re.Match[str], package: str | None) -> str:
    target = html.unescape(match.group(2)).strip()
    shown = target.rsplit(".", 1)[-1] if match.group(1) else target
    if package and not target.startswith("rxspike"):
        target = f"{package}.{target}"
    return (
        f'<autoref identifier="{html.escape(target)}" optional>'
        f"<code>{html.escape(shown)}</code></autoref>"
    )


def on_page_content(html_text: str, page: Any, **kwargs: Any) -> str:
    """Rewrite the roles of one rendered page."""
    path = page.file.src_uri
    package = None
    if path.startswith("reference/"):
        name = path.removeprefix("reference/").removesuffix(".md")
        package = "rxspike" if name == "index" else f"rxspike.{name}"
    html_text = _ROLE.sub(lambda match: _reference(match, package), html_text)
    return _PEP.sub(r'<a href="https://peps.python.org/pep-\1/">PEP \1</a>', html_text)
