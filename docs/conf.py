"""Sphinx configuration: Markdown pages (MyST) and the API reference from the docstrings (autodoc).

Built strictly (``make docs``: warnings are errors, every cross-reference must resolve).
"""

project = "torchdyn_arm"
author = "torchdyn_arm developers"
extensions = ["myst_parser", "sphinx.ext.autodoc", "sphinx.ext.napoleon", "sphinx.ext.mathjax"]
napoleon_google_docstring, napoleon_numpy_docstring = True, False
source_suffix = {".md": "markdown"}
exclude_patterns = ["_build"]
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3
html_theme = "furo"
html_title = "torchdyn_arm"
autodoc_member_order = "bysource"
autodoc_typehints = "description"
nitpicky = True
# names from other libraries (no intersphinx: the build needs no network)
nitpick_ignore_regex = [(r"py:.*", r"(torch|np|numpy|gym|gymnasium|nn|mujoco|pinocchio|stable_baselines3)(\..*)?"),
                        (r"py:.*", r"(Tensor|Callable|Sequence|Iterable|Mapping|Any|Path|Optional|AutoresetMode)"),
                        (r"py:.*", r"collections\.abc\..*")]
# a subclass of torch.autograd.Function or gymnasium.Env documents its own methods, not its base's
autodoc_inherit_docstrings = False


def _resolve_reexports(app, env, node, contnode):
    """Resolve ``torchdyn_arm.Name`` (the package's re-exports) and a bare ``Name`` used outside its module to
    the object's documented full name, when exactly one object has that name."""
    from sphinx.util.nodes import make_refnode

    target = node.get("reftarget", "")
    if node.get("refdomain") != "py" or not (target.count(".") == 1 and target.startswith("torchdyn_arm.")
                                               or "." not in target):
        return None
    name = target.rsplit(".", 1)[-1]
    domain = env.get_domain("py")
    hits = [(full, obj) for full, obj in domain.objects.items() if full.rsplit(".", 1)[-1] == name
            and full.startswith("torchdyn_arm.")]
    if len(hits) != 1:
        return None
    full, obj = hits[0]
    return make_refnode(app.builder, node["refdoc"], obj.docname, obj.node_id, contnode, full)


def _markdown_sections(app, what, name, obj, options, lines):
    """Gymnasium-style environment docstrings are Markdown (``## Heading``, pipe tables): turn their headings
    into rubrics and their tables into reStructuredText tables, in place."""
    if not any(line.startswith("## ") for line in lines):
        return
    out, i = [], 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("## "):
            out += [f".. rubric:: {line[3:].strip()}", ""]
        elif line.lstrip().startswith("|"):
            indent = line[: len(line) - len(line.lstrip())]
            rows = []
            while i < len(lines) and lines[i].lstrip().startswith("|"):
                cells = [c.strip() for c in lines[i].strip().strip("|").split("|")]
                if not all(set(c) <= set("-: ") for c in cells):
                    rows.append(cells)
                i += 1
            widths = [max(len(r[k]) for r in rows) for k in range(len(rows[0]))]
            rule = indent + "  ".join("=" * w for w in widths)
            body = [indent + "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
            out += [rule, body[0], rule, *body[1:], rule]
            continue
        else:
            out.append(line)
        i += 1
    lines[:] = out


def setup(app):
    app.connect("missing-reference", _resolve_reexports)
    app.connect("autodoc-process-docstring", _markdown_sections)
