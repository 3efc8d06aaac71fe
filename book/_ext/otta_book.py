"""Sphinx extension of the otta book: keeps every page free of requests to anything outside the built site.

Jupyter Book 1.x always loads sphinx-thebe, which writes the address of thebe on a CDN into every page (fetched
only when a reader launches live code, which this book never offers). Dropping its scripts from each page leaves
nothing in the pages that points off the machine.

It also numbers no figures: `otta site` numbers them per chapter page ("Figure 1." in each caption), and
sphinx-jupyterbook-latex switches Sphinx's numfig on, which would number them across the whole book.
"""

from __future__ import annotations


def _is_thebe(script) -> bool:
    filename = getattr(script, "filename", script) or ""
    body = (getattr(script, "attributes", None) or {}).get("body", "") or ""
    return "thebe" in str(filename) or "THEBE_JS_URL" in body or "thebe" in body


def drop_thebe(app, pagename, templatename, context, doctree):
    scripts = context.get("script_files")
    if scripts is not None:
        context["script_files"] = [s for s in scripts if not _is_thebe(s)]


def no_numfig(app, config):
    config.numfig = False


def setup(app):
    app.connect("config-inited", no_numfig, priority=900)
    app.connect("html-page-context", drop_thebe, priority=900)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
