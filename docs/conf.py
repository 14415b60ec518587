"""Sphinx configuration of the sqp_tan documentation.

Build (warnings are errors; no network access is needed)::

    python -m sphinx -W --keep-going -b html docs docs/_build/html

Links into the documentation of Python, NumPy, SciPy, CVXPY and xarray
(intersphinx) are opt-in, since they need those projects' inventories: set
``SQP_TAN_INTERSPHINX=1`` to fetch them over the network, or put
``<name>.inv`` files (``python.inv``, ``numpy.inv``, ...) in
``docs/_inventories/`` (or the folder ``SQP_TAN_INVENTORIES`` names) to build
offline. Without either, the build needs nothing beyond the machine.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# Document the working tree even when the package is not installed (editable or not).
sys.path.insert(0, str(ROOT))

import sqp_tan  # noqa: E402

# ---------------------------------------------------------------------------- project
project = "sqp_tan"
author = "sqp_tan developers"
copyright = "sqp_tan developers, BSD-3-Clause"
release = sqp_tan.__version__
version = ".".join(release.split(".")[:2])

# ---------------------------------------------------------------------------- extensions
extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "numpydoc",
    "myst_parser",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store", "**/.ipynb_checkpoints"]
templates_path: list[str] = []

#: the projects intersphinx may link to: name -> documentation root
INTERSPHINX_TARGETS = {
    "python": "https://docs.python.org/3",
    "numpy": "https://numpy.org/doc/stable",
    "scipy": "https://docs.scipy.org/doc/scipy",
    "cvxpy": "https://www.cvxpy.org",
    "xarray": "https://docs.xarray.dev/en/stable",
}


def intersphinx_setup(environ=os.environ) -> dict:
    """The ``intersphinx_mapping``: each project with a local inventory
    (``<folder>/<name>.inv``, the folder ``SQP_TAN_INVENTORIES`` or
    ``docs/_inventories``), and, when ``SQP_TAN_INTERSPHINX`` is set to anything but
    ``""`` or ``"0"``, every other one fetched from the network; empty otherwise."""
    folder = Path(environ.get("SQP_TAN_INVENTORIES") or ROOT / "docs" / "_inventories")
    online = environ.get("SQP_TAN_INTERSPHINX", "") not in ("", "0")
    mapping = {}
    for name, url in INTERSPHINX_TARGETS.items():
        local = folder / f"{name}.inv"
        if local.is_file():
            mapping[name] = (url, str(local))
        elif online:
            mapping[name] = (url, None)
    return mapping


intersphinx_mapping = intersphinx_setup()
if intersphinx_mapping:
    extensions.append("sphinx.ext.intersphinx")
intersphinx_timeout = 10

# Unresolved cross-references are not errors (nitpicky off): without intersphinx, the
# names of other projects have no target.
nitpicky = False
# Pages written by other engineers may not exist yet: index.md lists them in an
# ``optional-toctree`` (defined below), which keeps only the pages that exist.

# ---------------------------------------------------------------------------- MyST
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3
myst_dmath_double_inline = True

# ---------------------------------------------------------------------------- autodoc
autodoc_default_options = {
    "members": True,
    "member-order": "bysource",
    "show-inheritance": True,
}
autodoc_typehints = "none"          # numpydoc sections carry the types
autodoc_class_signature = "mixed"
autodoc_preserve_defaults = True    # show ``Q=None`` rather than a repr of an array
autoclass_content = "class"         # numpydoc documents __init__ parameters on the class

# ---------------------------------------------------------------------------- numpydoc
numpydoc_show_class_members = False      # autodoc lists the members; no duplicate tables
numpydoc_class_members_toctree = False
numpydoc_show_inherited_class_members = False
numpydoc_attributes_as_param_list = True
numpydoc_xref_param_type = False
numpydoc_validation_checks: set[str] = set()

# ---------------------------------------------------------------------------- HTML
html_theme = "alabaster"
html_title = f"sqp_tan {release}"
html_static_path: list[str] = []
html_theme_options = {
    "description": "Dual control by sequential convex programming for terrain-aided navigation",
    "fixed_sidebar": True,
}

# Matplotlib must never try to open a window while autodoc imports sqp_tan.campaign.plots.
os.environ.setdefault("MPLBACKEND", "Agg")


# ---------------------------------------------------------------------------- re-exports
def reexported_names(package=sqp_tan) -> list[tuple[str, str, str]]:
    """``(name, kind, defining module)`` of the public names re-exported by ``package``.

    Modules themselves are left out; so are private names and ``__version__``.
    """
    import inspect

    out = []
    names = getattr(package, "__all__", None) or list(vars(package))
    for name, obj in sorted((n, getattr(package, n)) for n in names):
        if name.startswith("_") or inspect.ismodule(obj):
            continue
        mod = getattr(obj, "__module__", None)
        if not mod or not mod.startswith(package.__name__ + ".") or mod == package.__name__:
            continue
        kind = "class" if inspect.isclass(obj) else "func" if callable(obj) else "data"
        out.append((name, kind, mod))
    return out


def _reexport_directive():
    from docutils import nodes
    from docutils.statemachine import StringList
    from sphinx.util.docutils import SphinxDirective

    class ReExports(SphinxDirective):
        """``.. sqp-tan-reexports::``: a table of the names ``sqp_tan`` re-exports."""

        has_content = False

        def run(self):
            rows = reexported_names()
            lines = [".. list-table::", "   :header-rows: 1", "",
                     "   * - Name", "     - Defined in"]
            for name, kind, mod in rows:
                lines += [f"   * - :{'py:' + kind}:`{name} <{mod}.{name}>`",
                          f"     - :mod:`{mod}`"]
            node = nodes.container()
            self.state.nested_parse(StringList(lines, source="sqp-tan-reexports"),
                                    self.content_offset, node)
            return node.children

    return ReExports


def _optional_toctree_directive():
    from docutils.statemachine import StringList
    from sphinx.directives.other import TocTree
    from sphinx.util import docname_join

    class OptionalTocTree(TocTree):
        """A ``toctree`` whose entries that name no existing document are dropped.

        For pages written separately (``solvers``, ``performance``, ``results``):
        the site builds, warnings as errors, before and after they land.
        """

        def run(self):
            found = self.env.found_docs
            kept = [e for e in self.content
                    if e.strip() and docname_join(self.env.docname, e.strip()) in found]
            if not kept:
                return []
            self.content = StringList(kept, source=self.content.source(0))
            return super().run()

    return OptionalTocTree


def setup(app):
    app.add_directive("sqp-tan-reexports", _reexport_directive())
    app.add_directive("optional-toctree", _optional_toctree_directive())
    return {"parallel_read_safe": True, "parallel_write_safe": True}
